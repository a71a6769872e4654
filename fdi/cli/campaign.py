"""``fdi campaign``: many runs with detection statistics, on every core or a Dask cluster."""

import os
import sys
from pathlib import Path

from ..studies.campaign import MAX_RUNS, MAX_WORKERS_PER_CORE, ROWS, load_campaign, read_rows, run_campaign
from ._options import CLIError, one_line_errors, positive_int, prepare_out

__all__ = ["register"]


def run(a):
    cores = os.cpu_count() or 1
    if a.workers is not None and a.scheduler is None and a.workers > MAX_WORKERS_PER_CORE * cores:
        raise CLIError(f"--workers {a.workers}: more than {MAX_WORKERS_PER_CORE} processes per core ({cores} cores) "
                       f"only adds start-up time and memory; expected at most {MAX_WORKERS_PER_CORE * cores}")
    campaign = load_campaign(a.file, max_runs=a.max_runs)
    out = prepare_out(a.out or Path("out") / "campaign" / Path(a.file).stem)
    print(f"{campaign.name}: {len(campaign)} runs ({campaign.engine} engine), "
          + (f"on the Dask cluster at {a.scheduler}" if a.scheduler else f"on {a.workers or os.cpu_count()} "
             "local processes") + f"; rows stream to {out / ROWS}")
    try:
        res = run_campaign(campaign, out, workers=a.workers, scheduler=a.scheduler, resume=a.resume,
                           limit=a.limit)
    except KeyboardInterrupt:
        rows, _ = read_rows(out / ROWS)
        print(f"\nfdi: campaign interrupted: {len(rows)} rows kept in {out / ROWS}; finish with --resume",
              file=sys.stderr)
        return 130
    print(f"{res['ran']} runs done now ({res['failed']} failed), {len(res['rows'])} of {len(campaign)} in total")
    if res["missing"]:
        print(f"{res['missing']} runs still missing; finish with --resume")
        return 0
    print(f"summary written to {out}/ (summary.json, summary.md, plots)")
    return 0


def register(subparsers):
    """Add ``fdi campaign FILE [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume]``."""
    p = subparsers.add_parser("campaign", help="run many scenarios and their detection statistics",
                              description="Run the campaign described by FILE (TOML, see docs/campaigns.md), "
                              "streaming one row per run to OUT/rows.jsonl, then write OUT/summary.json, "
                              "summary.md and plots.")
    p.add_argument("file", help="campaign file (TOML)")
    p.add_argument("--out", help="output folder (default: out/campaign/<file name>)")
    p.add_argument("--workers", type=positive_int, help="local processes (default: every core)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--resume", action="store_true", help="run only the runs missing from OUT/rows.jsonl")
    p.add_argument("--limit", type=positive_int, help="run at most this many of the missing runs")
    p.add_argument("--max-runs", type=positive_int, default=None,
                   help=f"most runs the file may expand to ({MAX_RUNS:,}); a larger campaign is refused, saying how "
                        "many runs it would be")
    p.set_defaults(func=run)
    return one_line_errors(p)
