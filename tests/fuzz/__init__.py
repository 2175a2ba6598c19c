"""Property-based fuzzing of every receiver, of scenario files and of the command line."""

from collections import Counter

CASES: Counter[str] = Counter()  # generated cases per receiver, reported at the end of the session
