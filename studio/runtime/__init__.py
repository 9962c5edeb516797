"""The runtime of `studio serve`: control loop, learner thread, feedback channel, key map."""
