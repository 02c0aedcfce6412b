"""Small campaigns for the tests (fast: few runs, short stop windows)."""

from __future__ import annotations

from stereovs.campaign import spec

SMALL = {
    "laws": ["pbvs-euclidean", "pbvs-two-lines"],
    "runs": 24,
    "seed": 3,
    "chunk_runs": 8,
    "start": {"rotation_deg": [0.0, 60.0], "translation_m": [0.0, 0.2]},
    "overrides": {"iterations": 150},
}


def small(**changes) -> spec.CampaignSpec:
    data = {**SMALL, **changes}
    return spec.from_dict(data, source="<test campaign>", name="small")


def toml_text(data: dict) -> str:
    """A minimal TOML writer for flat test tables (strings, numbers, lists, one level of tables)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f'"{k}" = {val(x)}' for k, x in v.items()) + "}"
        return repr(v)

    lines = [f"{k} = {val(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f'"{kk}" = {val(vv)}' for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
