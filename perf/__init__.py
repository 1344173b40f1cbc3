"""Benchmarks: timings with warm-up and repetitions, against OpenCV in the same run."""
