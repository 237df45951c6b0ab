"""``python -m benchmarks``: run the benchmark sections, print a table, write JSON.

Usage::

    python -m benchmarks                 # full run (under 15 minutes on 2 cores)
    python -m benchmarks --quick         # short run (under a minute)
    python -m benchmarks --only laplace,arap
    python -m benchmarks --output other.json --markdown perf.md

The exit status is 0 when every section ran (whatever the targets say:
PASS/FAIL are results, not errors), 1 when a section raised, 2 on bad
arguments.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import sys
import time
import traceback
from pathlib import Path

from benchmarks.common import Section, jsonable, machine_info, unavailable
from benchmarks.report import markdown, text_report

#: Section name -> (module, keyword arguments of its ``run`` for the full and quick runs).
SECTIONS: dict[str, tuple[str, dict, dict]] = {
    "laplace": (
        "benchmarks.laplace_bench",
        {},
        {"sizes": (1_000, 10_000, 100_000), "budget": 0.3, "align_repeats": 100},
    ),
    "arap": (
        "benchmarks.arap_bench",
        {},
        {"sizes": (100, 1_000), "relaxed_only_sizes": (), "peer_sizes": (1_000,),
         "budget": 0.3, "min_repeats": 2, "peer_timeout": 20.0, "peer_repeats": 1},
    ),
    "retime": (
        "benchmarks.retime_bench",
        {},
        {"sizes": (1_000,), "quintic_only_sizes": (100_000,), "budget": 0.5,
         "lasa_shapes": ("GShape", "NShape")},
    ),
    "cli": ("benchmarks.cli_bench", {}, {"repeats": 5}),
    "constraints": ("benchmarks.constraints_bench", {},
                    {"budget": 0.3, "big": 3_000, "process_repeats": 2, "large": (),
                     "field_sizes": (1_000,)}),
    "constraints-arap": ("benchmarks.constraints_arap_bench", {},
                         {"budget": 0.3, "big": 3_000}),
    "orientation": (
        "benchmarks.orientation_bench",
        {},
        {"shapes": ("Sshape",), "speed_sizes": (1_000, 100_000), "budget": 0.3},
    ),
    "batch": ("benchmarks.batch_section", {}, {"files": 100, "repeats": 1}),
    "replan": ("benchmarks.replan_bench", {},
               {"steps": 200, "arap_steps": 100, "pipe_steps": 100}),
    "closed": ("benchmarks.closed_bench", {}, {"sizes": (1_000, 10_000), "repeats": 1,
                                               "retime_n": 1_000}),
    "closed-laplace": ("benchmarks.closed_laplace_bench", {},
                       {"sizes": (1_000, 10_000), "budget": 0.2, "clarabel_up_to": 1_000}),
    "io": ("benchmarks.io_bench", {}, {"n": 200_000, "repeats": 1, "batch_files": 100,
                                      "batch_repeats": 1}),
}

DEFAULT_OUTPUT = Path(__file__).resolve().parent / "results.json"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description="Speed, scaling and accuracy of laptraj against peers, in one run.",
    )
    parser.add_argument("--quick", action="store_true",
                        help="smaller sizes and fewer repetitions (under a minute)")
    parser.add_argument("--only", metavar="SECTION[,SECTION]",
                        help=f"run only these sections ({', '.join(SECTIONS)})")
    parser.add_argument("--output", metavar="FILE", type=Path, default=DEFAULT_OUTPUT,
                        help="JSON results file (default: benchmarks/results.json)")
    parser.add_argument("--markdown", metavar="FILE", type=Path,
                        help="also write the tables as Markdown to FILE")
    args = parser.parse_args(argv)
    if args.only:
        names = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = [s for s in names if s not in SECTIONS]
        if unknown or not names:
            parser.error(f"--only: unknown section(s) {', '.join(unknown) or '(none given)'}; "
                         f"expected some of {', '.join(SECTIONS)}")
        args.sections = names
    else:
        args.sections = list(SECTIONS)
    return args


def run_section(name: str, quick: bool) -> tuple[Section, bool]:
    """Run one section; ImportError of its library pieces makes it 'not available'."""
    module_name, full, short = SECTIONS[name]
    started = time.perf_counter()
    try:
        module = importlib.import_module(module_name)
        section = module.run(**(short if quick else full))
    except ImportError as err:
        return unavailable(name, name, f"{type(err).__name__}: {err}"), True
    except Exception as err:  # report and go on with the other sections
        traceback.print_exc()
        section = unavailable(name, name, f"raised {type(err).__name__}: {err}")
        section.seconds = time.perf_counter() - started
        return section, False
    section.seconds = time.perf_counter() - started
    return section, True


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    started = datetime.datetime.now(datetime.timezone.utc)
    info = machine_info()
    mode = "quick" if args.quick else "full"
    header = (
        f"laptraj benchmarks ({mode} run) {started.isoformat(timespec='seconds')}\n"
        f"python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, "
        f"toppra {info['toppra']}, {info['cpu_count']} CPUs ({info['processor']}), "
        f"load average at start {_load(info['load_average'])} (the machine may be shared: "
        "ratios measured in the same run are what count)"
    )
    print(header, file=sys.stderr, flush=True)
    sections, ok = [], True
    for name in args.sections:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        section, fine = run_section(name, args.quick)
        ok &= fine
        sections.append(section)
        print(f"  {name}: {section.seconds:.1f} s", file=sys.stderr, flush=True)
    finished = datetime.datetime.now(datetime.timezone.utc)
    try:
        end_load = list(os.getloadavg())
    except OSError:  # pragma: no cover
        end_load = None
    print(text_report(sections, header + f"\nload average at end {_load(end_load)}"))
    results = {
        "timestamp": started.isoformat(timespec="seconds"),
        "finished": finished.isoformat(timespec="seconds"),
        "seconds": (finished - started).total_seconds(),
        "mode": mode,
        "argv": sys.argv[1:] if argv is None else list(argv),
        "machine": {**info, "load_average_end": end_load},
        "sections": [s.as_dict() for s in sections],
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.output.with_name(args.output.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(results), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, args.output)
    if args.markdown:
        args.markdown.write_text(markdown(sections))
    return 0 if ok else 1


def _load(load) -> str:
    return "n/a" if not load else "/".join(f"{x:.2f}" for x in load)


if __name__ == "__main__":
    sys.exit(main())
