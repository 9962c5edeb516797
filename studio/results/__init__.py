"""Reading recorded runs back: the report of one run or a sweep, its curves, and the paper's figures.

Nothing here imports torch, so that `studio report` works on a machine that only has the results.
"""
