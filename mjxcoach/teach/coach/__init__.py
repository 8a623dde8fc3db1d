"""The browser coach: Play-to-Coach with real people (``train.py coach``).

* :mod:`~mjxcoach.teach.coach.session`: one participant's protocol and teacher (the simulated
  study's teacher, updated with real outcomes; replayable from the committed rounds);
* :mod:`~mjxcoach.teach.coach.store`: the study folder's SQLite database and the CSV export;
* :mod:`~mjxcoach.teach.coach.server`: the web server (Starlette on uvicorn), the physics in C
  MuJoCo (:mod:`mjxcoach.sim.live`), the participant's and the experimenter's pages.

The web stack is an optional extra: ``pip install 'mjxcoach[coach]'``.
"""
