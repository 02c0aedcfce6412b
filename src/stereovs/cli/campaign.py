"""``stereovs campaign``: many servo runs from sampled start poses, summarised per law.

Exit status: 0 when every run is on disk (computed or resumed), 1 when runs are missing (chunks
that failed twice are listed in ``summary.json``; running the same command again computes
them), 2 on bad input (also: the folder is locked by another campaign or holds another one),
130 on Ctrl-C, 143 on SIGTERM (128 + the signal; the chunks on disk stay, the workers are
stopped).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from stereovs import jsonio
from stereovs.errors import ConfigError


def register(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="run a campaign of servo runs from sampled start poses (success rates with 95%% CIs)",
        description="Run every selected law from the same sampled start poses; write summary.json, runs.csv, "
                    "plots and index.md/index.html. An interrupted campaign resumes from the chunks on disk.",
    )
    p.add_argument("file", nargs="?", default=None,
                   help="campaign TOML file or built-in campaign name (see --list); default: flags only")
    p.add_argument("--law", dest="laws", action="extend", nargs="+", default=None, metavar="L",
                   help="law name or shell pattern (e.g. 'pbvs-*'); replaces the file's laws")
    p.add_argument("--runs", type=int, default=None, help="runs per law")
    p.add_argument("--out", default=None, help="output folder (default: out/campaigns/<name>)")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local process pool (default) or a Dask cluster")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="Dask scheduler address (with --engine dask); without it a LocalCluster on 127.0.0.1 is started")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count; 1 = in this process)")
    p.add_argument("--chunk-runs", type=int, default=None, help="runs per chunk (does not change the results)")
    p.add_argument("--batch-runs", type=int, default=None,
                   help="runs computed at once; a larger chunk streams through the batch (does not change the results)")
    p.add_argument("--seed", type=int, default=None, help="campaign seed")
    p.add_argument("--scenario", default=None, help="base scenario (built-in name or TOML path): object, rig, gains, stop rule")
    p.add_argument("--rotation-deg", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="range of the start rotation angle (deg)")
    p.add_argument("--translation-m", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="range of the start translation offset (m)")
    p.add_argument("--axis", default=None, help="rotation axis: sphere, optical, image_plane or x,y,z")
    p.add_argument("--noise-px", type=float, default=None, help="image noise half-width (px), thesis model")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a campaign key (dotted, TOML value), e.g. --set start.angle_distribution='\"haar\"' "
                        "--set calibration_error.rotation_deg=[0.5,0,0]")
    p.add_argument("--overwrite", action="store_true", help="discard a different campaign stored in --out")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--list", action="store_true", help="list the built-in campaigns and exit")
    p.set_defaults(func=run_campaign_cmd)


def _flag_overrides(args) -> list[str]:
    ov = []
    if args.laws:
        ov.append(f"laws={json.dumps(args.laws)}")
    for key, val in (("runs", args.runs), ("seed", args.seed), ("chunk_runs", args.chunk_runs), ("batch_runs", args.batch_runs)):
        if val is not None:
            ov.append(f"{key}={val}")
    if args.scenario is not None:
        ov.append(f"scenario={json.dumps(args.scenario)}")
    if args.rotation_deg is not None:
        ov.append(f"start.rotation_deg={json.dumps(list(args.rotation_deg))}")
    if args.translation_m is not None:
        ov.append(f"start.translation_m={json.dumps(list(args.translation_m))}")
    if args.axis is not None:
        if "," in args.axis:
            try:
                vec = [float(x) for x in args.axis.split(",")]
            except ValueError:
                raise ConfigError(f"--axis: expected sphere, optical, image_plane or x,y,z, got {args.axis!r}") from None
            ov.append(f"start.axis={json.dumps(vec)}")
        else:
            ov.append(f"start.axis={json.dumps(args.axis)}")
    if args.noise_px is not None:
        ov.append(f"noise.pixel={args.noise_px}")
    return ov + list(args.overrides)


def run_campaign_cmd(args) -> int:
    from stereovs.campaign import runner, spec
    from stereovs.cli import outdir
    from stereovs.tables import read_toml

    if args.list:
        for name in spec.builtin_names():
            data = read_toml(spec.builtin_dir() / f"{name}.toml", f"<builtin campaign {name}>")
            print(f"{name:<24} {data.get('title', '')}")
        return 0
    for flag, val, top in (("--workers", args.workers, runner.MAX_WORKERS), ("--runs", args.runs, spec.MAX_RUNS),
                           ("--chunk-runs", args.chunk_runs, spec.MAX_CHUNK_RUNS),
                           ("--batch-runs", args.batch_runs, spec.MAX_CHUNK_RUNS)):
        if val is not None and not 1 <= val <= top:
            raise ConfigError(f"{flag}: must be an integer in 1..{top} (got {val})")
    camp = spec.load(args.file, _flag_overrides(args))
    opts = runner.RunOptions(engine=args.engine, workers=args.workers, scheduler=args.scheduler,
                             progress=not args.quiet, overwrite=args.overwrite)
    out = outdir.prepare(Path("out") / "campaigns" / camp.name if args.out is None else args.out, "--out", files=("summary.json", "runs.csv"))
    try:
        result = runner.run_campaign(camp, out, opts, write_report=True, figures=not args.no_plots)
    except KeyboardInterrupt as exc:
        n = len(list((out / "chunks").glob("*/runs-*.npz")))
        how = str(exc) if isinstance(exc, runner.Interrupted) else "interrupted"
        print(f"\nstereovs: {how}; {n} chunk(s) are on disk in {out}; run the same command to resume",
              file=sys.stderr)
        return 128 + getattr(exc, "signum", 2)
    summary = result.summary
    for law, s in summary["laws"].items():
        print(jsonio.dumps({"law": law, "runs": s["runs"], "success_rate": s["success_rate"],
                          "success_ci95": s["success_ci95"], "outcomes": s["outcomes"]}))
    print(f"wrote {out}/summary.json, {out}/runs.csv, {out}/index.html"
          + (f" (resumed {result.chunks_resumed} of {result.chunks_total} chunks)" if result.chunks_resumed else ""))
    if result.failed_chunks:
        for f in result.failed_chunks:
            print(f"stereovs: chunk {f['law']} runs {f['start']}–{f['stop'] - 1} failed twice: {f['error']}", file=sys.stderr)
    if not result.complete:
        print(f"stereovs: campaign incomplete ({result.runs_missing} run(s) missing, {len(result.failed_chunks)} chunk(s) "
              "failed); run the same command again to compute them", file=sys.stderr)
        return 1
    return 0
