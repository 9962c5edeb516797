"""One run of each kind a command starts: simulate, serve, teach, pretrain, evaluate and check.

A command (studio/commands/) parses its flags and calls one of these; a run builds the env, the
learner and the session from studio.runtime and drives them to the end.
"""
