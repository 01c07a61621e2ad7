"""The simulation: the SRB character in its world, independent of any task.

* :mod:`~srb_env.sim.simulation`: :class:`Simulation` (``step(control)``, ``reset``,
  ``push``, ``snapshot``), built from a :class:`~srb_env.sim.config.SimConfig`.
* :mod:`~srb_env.sim.substep`: the compiled inputs of one QP step (reference, feet,
  contacts, PD law).
* :mod:`~srb_env.sim.reference_clock`: the reference at the reference time tau.
* :mod:`~srb_env.sim.feet`: landing targets (eq. 1, 4), the filtered feet (eq. 2-3) and
  their contact points on the terrain.
* :mod:`~srb_env.sim.lqr_filter`: the LQR mass-particle filter.
* :mod:`~srb_env.sim.srb_sim`, :mod:`~srb_env.sim.rigid_body`: the rigid body's step and
  its integrator.
* the contact QP: :mod:`~srb_env.sim.friction_geometry`,
  :mod:`~srb_env.sim.contact_qp_kernels`, :mod:`~srb_env.sim.osqp_stance_solver`
  (the one module that imports osqp), :mod:`~srb_env.sim.contact_qp` (``ContactQp``), and
  :mod:`~srb_env.sim.box_qp` (a compiled exact solver of the same problem).

See docs/architecture.md and docs/simulation.md.
"""
