"""``stereovs simulate``, ``stereovs scenarios`` and ``stereovs laws``."""

from __future__ import annotations

from pathlib import Path

from stereovs import jsonio


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run one servoing scenario (built-in name or TOML file)")
    p.add_argument("scenario", help="built-in scenario name (see `stereovs scenarios`) or path to a TOML file")
    p.add_argument("--out", default=None, help="output folder (default: out/<scenario>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set noise.pixel=1.0 --set initial.rotation=[0,0,30]")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run_simulate)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_scenarios)

    p = sub.add_parser("laws", help="list the control laws and their options")
    p.set_defaults(func=run_laws)


def run_simulate(args) -> int:
    from stereovs.sim import engine, outputs, scenario

    from stereovs.cli import outdir

    sc = scenario.load(args.scenario, args.overrides)
    # the output folder is checked before the run, so a bad --out costs no simulation
    out = outdir.prepare(Path("out") / sc.name if args.out is None else args.out, "--out", files=("summary.json", "trajectory.csv"))
    res = engine.simulate(sc)
    summary = outputs.write_run(out, sc, res, figures=not args.no_figures)
    print(jsonio.dumps({k: summary[k] for k in ("scenario", "law", "status", "reached_goal", "iterations",
                                              "final_rotation_error_deg", "final_translation_error_m")}))
    files = ["summary.json", "trajectory.csv", *summary.get("figures", [])]  # the plant's figures included
    print(f"wrote {len(files)} files in {out}/: {', '.join(files)}")
    return 0


def run_scenarios(args) -> int:
    from stereovs.sim import scenario
    from stereovs.tables import read_toml

    rows = []
    for name in scenario.builtin_names():
        data = read_toml(scenario.builtin_dir() / f"{name}.toml", f"<builtin {name}>")
        meta = data.get("meta", {})
        rows.append({"name": name, "law": data.get("law"), "figure": meta.get("figure", ""), "title": meta.get("title", "")})
    if args.json:
        print(jsonio.dumps(rows, indent=2))
    else:
        w = max(len(r["name"]) for r in rows)
        for r in rows:
            fig = f"Fig. {r['figure']}" if r["figure"] and not str(r["figure"]).startswith("§") else r["figure"]
            print(f"{r['name']:<{w}}  {r['law']:<16} {fig:<10} {r['title']}")
    return 0


def run_laws(args) -> int:
    from stereovs.control import registry

    for name in registry.names():
        law = registry.get(name)
        print(f"{name:<18} {law.summary}  [{law.thesis_ref}]")
        for key, spec in law.options.items():
            ch = f" one of {spec.choices}" if spec.choices else ""
            print(f"{'':<20}option {key} ({spec.type.__name__}, default {spec.default!r}{ch}): {spec.doc}")
    return 0
