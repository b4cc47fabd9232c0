"""The options the fuzzing runs through the command line, and the hostile values it
gives them: one list for the suite's ``test_fuzz.py`` and the longer run in
``benchmarks/fuzz.py``."""

HOSTILE_VALUES = [
    "0", "1", "-1", "5", "0.02", "-0.5", "1e-300", "1e300", "-1e300", "1e9", "nan", "inf",
    "-inf", "1_0", "0x10", "", " ", "-", "--", "1:2", "-10:10", "0:50:0.5", "0:1e6:1e-3", "5:1",
    "1,2", "-1,2", "1,2,3", "a=1", "spin=5", "thrust_level=0.1", "alpha=1e300", "\u0663", "1e",
    "9" * 120, "=", ",", ":", "thrust_scale=1", "ignition_time", "fit", "filter", "both",
]  # fmt: skip
COMMAND_OPTIONS = {
    "filter": ["--noise", "--spin-range", "--fix", "--free", "--timeout", "--thrust",
               "--columns", "--missile"],
    "batch": ["--jobs", "--noise", "--spin-range", "--fix", "--free", "--estimator", "--loss",
              "--columns"],
    "design": ["--spin", "--rate", "--duration", "--noise", "--alpha", "--phase",
               "--ring-radius", "--free", "--budget", "--budget-at", "--units"],
    "study": ["--spin", "--alpha", "--phase", "--rate", "--duration", "--noise", "--noise-rho",
              "--ignition-time", "--offset", "--runs", "--seed", "--estimator", "--free",
              "--perturb", "--jobs"],
}  # fmt: skip
