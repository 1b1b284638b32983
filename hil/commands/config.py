"""`hil config check FILE` and `hil config reference`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from hil.config import CONFIG_DIR, ExperimentConfig, config_to_dict, load_config
from hil.schema import reference_rows

README = CONFIG_DIR.parent / "README.md"
HELP = "validate a config and print it resolved (check), or print the config reference"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check", help="validate FILE; print the resolved config (all defaults filled in)"
    )
    check.add_argument("file", help="YAML experiment config")
    check.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    check.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    check.set_defaults(_run=run_check)
    ref = sub.add_parser("reference", help="print the config reference (Markdown table)")
    ref.add_argument(
        "--update-readme", action="store_true", help="rewrite the table in README.md in place"
    )
    ref.set_defaults(_run=run_reference)


def run(args: argparse.Namespace) -> int:  # pragma: no cover - subcommands set _run
    return 2


def run_check(args: argparse.Namespace) -> int:
    cfg = load_config(args.file)
    if args.quiet:
        return 0
    data = config_to_dict(cfg)
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(f"# {args.file}: valid (schema_version {cfg.schema_version})")
        print(yaml.safe_dump(data, sort_keys=False), end="")
    return 0


def reference_markdown() -> str:
    """The config reference, generated from the dataclasses (the README embeds it)."""
    lines = ["| key | type | default | meaning |", "|---|---|---|---|"]
    for key, tp, default, doc in reference_rows(ExperimentConfig):
        cells = [
            f"`{key}`",
            tp,
            f"`{default}`" if default not in ("required", "(section)") else default,
            doc,
        ]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


START, END = "<!-- config-reference:start -->\n", "<!-- config-reference:end -->"


def update_readme(readme: Path = README) -> None:
    text = readme.read_text(encoding="utf-8")
    head, rest = text.split(START, 1)
    _old, tail = rest.split(END, 1)
    readme.write_text(head + START + reference_markdown() + END + tail, encoding="utf-8")


def run_reference(args: argparse.Namespace) -> int:
    if args.update_readme:
        update_readme()
        print(f"updated {README}")
    else:
        print(reference_markdown(), end="")
    return 0
