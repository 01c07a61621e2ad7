"""Physics core of the SRB simulation: swing-foot filter, rigid body, contact QP.

Modules: :mod:`~srb_env.sim.lqr_filter`,
:mod:`~srb_env.sim.rigid_body`, :mod:`~srb_env.sim.contact_qp`,
:mod:`~srb_env.sim.srb_sim`. See docs/simulation.md.
"""
