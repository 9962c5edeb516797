"""The runtime of `studio serve`: the two sessions on one contract (``protocol.Session``: real time in
``session``, lockstep in ``lockstep``), what they record (``record``), the learner thread, the feedback
channel, the key map (``keys``) and the teacher hub."""
