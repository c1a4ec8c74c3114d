"""`maritime-sod evaluate`: COCO bbox evaluation of a results file against ground truth.

Examples:

    maritime-sod evaluate instances_val.json result.json
    maritime-sod evaluate instances_val.json result.json --protocol seadronessee --by-altitude --by-source
    maritime-sod evaluate gt.json pred.json --by-altitude 0,30,60,120 --json > metrics.json

Prints a table (AP, AP50, AP75, the thesis's AP50 per object size, AR100; per class and per group), or with
`--json` one JSON object (keys `AP`, `AP50`, `AP75`, `AP50_small`, `AP50_medium`, `AP50_large`,
`per_class`, `by_altitude` ..., and the rescue metric `swimmer_recall_at_1fppi` with its operating point
in `rescue`; -1 marks undefined values). See `maritime_sod.eval.coco_eval`.
"""
from __future__ import annotations

import argparse
import json
from typing import List, Optional, Union

__all__ = ["register", "run", "parse_edges"]


def parse_edges(text: Optional[str]) -> Union[bool, List[float], None]:
    """`--by-altitude` value: None (absent), `"default"` -> True, `"0,50,100"` -> [0.0, 50.0, 100.0]."""
    if text is None:
        return None
    if text == "default":
        return True
    try:
        return [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--by-altitude: expected comma-separated numbers such as 0,50,100,150, got {text!r}") from None


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("evaluate", help="COCO / SeaDronesSee bbox evaluation of a results file",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("gt", metavar="GT.json", help="COCO ground truth (e.g. SeaDronesSee instances_val.json)")
    p.add_argument("predictions", metavar="PRED.json", help="COCO results file (list of image_id, category_id, "
                                                           "bbox [x, y, w, h], score)")
    p.add_argument("--protocol", choices=["coco", "seadronessee"], default="coco",
                   help="coco (default) or the official SeaDronesSee per-category average")
    p.add_argument("--by-altitude", nargs="?", const="default", default=None, metavar="EDGES",
                   help="metrics per (low, high] altitude bin; EDGES default 0,50,100,150 (plus >150 and unknown)")
    p.add_argument("--by-source", action="store_true", help="metrics per image source and per camera preset")
    p.add_argument("--categories", metavar="IDS", help="comma-separated category ids (default: all but 0)")
    p.add_argument("--altitude-from-filename", action="store_true",
                   help="read MOBDrone-style altitudes ('_40m_') from file names when meta has none")
    p.add_argument("--max-fppi", type=float, default=1.0, metavar="F",
                   help="false alarms per image allowed by the rescue metric, swimmer recall at <= F false alarms "
                        "per image (default 1; JSON key swimmer_recall_at_<F>fppi)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--verbose", action="store_true", help="show pycocotools' own output")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from maritime_sod.eval import evaluate_coco, format_metrics

    categories = None
    if args.categories:
        try:
            categories = [int(c) for c in args.categories.split(",") if c.strip()]
        except ValueError:
            raise ValueError(f"--categories: expected comma-separated ints, got {args.categories!r}") from None
    if not 0 <= args.max_fppi < float("inf"):
        raise ValueError(f"--max-fppi: expected a finite number >= 0 (false alarms per image), got {args.max_fppi!r}")
    result = evaluate_coco(args.gt, args.predictions, protocol=args.protocol, by_altitude=parse_edges(args.by_altitude),
                           by_source=args.by_source, categories=categories,
                           altitude_from_filename=args.altitude_from_filename, verbose=args.verbose,
                           max_fppi=args.max_fppi)
    print(json.dumps(result) if args.json else format_metrics(result))
    return 0
