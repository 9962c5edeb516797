"""What every layer shares: the typed configs, the flags built from them, the methods and the error users see.

Nothing here imports torch, so that every layer may import it (the learner cost table the configs hold
lives beside the schedule that spends it, studio.learners.schedule, which needs no torch either).
"""
