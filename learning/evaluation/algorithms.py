"""The names of the algorithms a run trains and compares (no heavy imports,
so the web app can name them without loading torch)."""

ALGORITHM_NAMES = ("AlignDiff", "GC", "SM", "TDL")
BASELINE_NAMES = ALGORITHM_NAMES[1:]
# How long the baselines train (`ExperimentSpec.budget`): "steps", their own
# step counts; "equal", as long as AlignDiff trains.
BUDGETS = ("steps", "equal")
