"""Benchmarks behind `reachset bench`: each capability timed against its named baseline in the
same run. Compile time is reported apart from run time; run times are medians of repeats."""
