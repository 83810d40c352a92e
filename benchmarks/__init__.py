"""The benchmark scripts (run each as ``python benchmarks/<script>.py``; see its docstring).

A package so that the scripts and the tests share :mod:`benchmarks._harness` under one name.
"""
