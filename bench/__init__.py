"""Benchmarks. Each ``bench_*.py`` module has ``main()``; all use :mod:`bench.harness`."""
