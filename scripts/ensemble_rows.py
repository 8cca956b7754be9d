"""Set an ensemble's rows beside a single run's: which verdicts change from a value to a range.

    python scripts/ensemble_rows.py SINGLE_DIR ENSEMBLE_DIR [--json FILE]

SINGLE_DIR is ``octoarm reproduce -o SINGLE_DIR`` (one unperturbed run), ENSEMBLE_DIR is
``octoarm reproduce --ensemble N -o ENSEMBLE_DIR``. Prints one line per row of the paper
comparison: the single run's value and verdict, the ensemble's median, 5-95 % range and
verdict ("undecided" where the members disagree), flagged CHANGED where the verdict differs
(or the row is missing from the single run). ``--json`` also writes the rows as a list.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _verdict(row: dict) -> str:
    if row.get("undecided"):
        return "undecided"
    return {True: "agrees", False: "disagrees", None: "-"}[row["agrees"]]


def rows(single: Path, ensemble: Path) -> list[dict]:
    """Each ensemble row with the single run's value and verdict beside it."""
    one = json.loads((single / "reproduce_summary.json").read_text())
    many = json.loads((ensemble / "reproduce_summary.json").read_text())
    out = []
    for study, s in many["studies"].items():
        alone = {(r["figure"], r["quantity"]): r
                 for r in one["studies"].get(study, {}).get("comparisons", [])}
        for r in s["comparisons"]:
            a = alone.get((r["figure"], r["quantity"]))
            out.append({
                "study": study, "figure": r["figure"], "quantity": r["quantity"],
                "paper": r["paper"],
                "single": None if a is None else a["octoarm"],
                "single_value": None if a is None else a["value"],
                "single_verdict": None if a is None else _verdict(a),
                "median": r["value"], "low": r.get("low"), "high": r.get("high"),
                "members": r.get("members"), "ensemble": r["octoarm"],
                "ensemble_verdict": _verdict(r),
                "changed": a is None or _verdict(a) != _verdict(r),
            })
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("single", type=Path)
    parser.add_argument("ensemble", type=Path)
    parser.add_argument("--json", type=Path, default=None, metavar="FILE")
    args = parser.parse_args()
    try:
        table = rows(args.single, args.ensemble)
    except (OSError, ValueError, KeyError) as err:  # not a reproduce folder: one line, exit 2
        parser.error(f"{err}: SINGLE_DIR and ENSEMBLE_DIR must each hold the "
                     "reproduce_summary.json of an 'octoarm reproduce' run")
    for r in table:
        flag = "CHANGED " if r["changed"] else ""
        print(f"{flag}{r['study']} | {r['figure']} | {r['quantity']} | single {r['single']} "
              f"[{r['single_verdict']}] | ensemble {r['ensemble']} [{r['ensemble_verdict']}]")
    changed = sum(r["changed"] for r in table)
    print(f"{len(table)} rows, {changed} verdicts changed")
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
