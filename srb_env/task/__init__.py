"""The tracking task around the SRB simulation: what the policy sees, does and is paid.

One concept per module, pure functions for the maths (the env class only holds state):

* :mod:`~srb_env.task.reference_track`: the reference at one reference time, fast.
* :mod:`~srb_env.task.phase`: the motion phase and its adjustment (supplement section 2,
  eq. 5 and the contact-timing rule).
* :mod:`~srb_env.task.feet`: swing-foot landing targets (eq. 1, 4), the LQR-filtered
  foot state (eq. 2-3) and the contact points on the terrain.
* :mod:`~srb_env.task.action`: validation and scaling of the 10-D action.
* :mod:`~srb_env.task.observation`: the observation vector in the heading frame.
* :mod:`~srb_env.task.reward`: the tracking reward.
* :mod:`~srb_env.task.termination`: the supplement's termination rules.
* :mod:`~srb_env.task.push`: push schedules (external forces on the body).

See docs/environment.md for every entry, unit and default.
"""
