"""``srb-live``: the SRB character running live in a local web page (docs/live.md).

A viser server (``srb_live.app``) draws the terrain, the SRB, its contacts and forces and
the full body (MMIK frame by frame, ``mmik.stream``) while one simulation thread steps a
shipped policy at its policy rate in real time (``srb_live.pacing``); the page's controls
go through ``srb_live.session.LiveSession``, which alone touches the env.
"""
