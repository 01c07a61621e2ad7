"""Physics core of the SRB simulation: swing-foot filter, rigid body, contact QP.

Modules: :mod:`~srb_env.sim.lqr_filter`, :mod:`~srb_env.sim.rigid_body`, the contact QP
(:mod:`~srb_env.sim.friction_geometry`, :mod:`~srb_env.sim.contact_qp_kernels`,
:mod:`~srb_env.sim.osqp_stance_solver`, :mod:`~srb_env.sim.contact_qp`) and
:mod:`~srb_env.sim.srb_sim`. See docs/simulation.md.
"""
