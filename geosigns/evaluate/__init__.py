"""Evaluation shared by training and benchmarks: detection AP and matching (:mod:`.detection`)."""
