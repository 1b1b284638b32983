"""Harness self-check: a dict lookup against a no-op, to show the harness's own floor."""

from bench.harness import compare, report


def main() -> None:
    d = {i: i for i in range(1000)}
    c = compare(
        "dict lookup", lambda: d[500], "no-op lambda", lambda: None, calls_per_round=20000, rounds=5
    )
    report("harness_selfcheck", [c])


if __name__ == "__main__":
    main()
