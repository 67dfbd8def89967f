"""Write the figures quoted in README.md and docs/ from the runs and benchmarks that produce them.

Each quoted block sits between ``<!-- figures:NAME -->`` and ``<!-- /figures:NAME -->``; this
script replaces what is between with what it measures here, and leaves everything else alone:

* ``quickstart`` (README): the output of the README's first command, run now;
* ``builtin`` (docs/controller.md) and ``table2`` (docs/tiltwing_transition.md): the built-in
  controller's missions, run now, and the tilt-wing's transitions beside the paper's Table 2;
* ``px4_summary`` (README) and ``px4_results`` (docs/px4.md): the tables that
  ``bench/missions_campaign.py --md FILE`` wrote (``--px4 FILE`` once per campaign);
* ``builtin_summary`` (README) and ``builtin_results`` (docs/autopilot.md): the same for the
  built-in autopilot (``bench/missions_campaign.py --autopilot builtin --md FILE``, ``--builtin FILE``);
* ``lockstep`` (docs/px4.md and docs/benchmarks.md): the output of ``bench/bench_px4_lockstep.py``
  (``--lockstep FILE``);
* ``fuzz`` (docs/benchmarks.md): the output of ``bench/bench_fuzz.py`` (``--fuzz FILE``);
* ``weather`` (docs/controller.md): the built-in controller in wind and turbulence, the tables
  ``bench/bench_weather.py --md FILE`` wrote (``--weather FILE``, once per table);
* ``px4_trims`` (docs/px4.md): the PX4 airframes' level trims and stall margins (``sitl.px4.derive``),
  run now; ``px4_weather`` (there): ``bench/missions_campaign.py --wind/--turbulence --md FILE``
  (``--px4-weather FILE``); ``ardupilot_weather`` (docs/ardupilot.md): the same with ArduPilot
  (``--ardupilot-weather FILE``); ``builtin_weather`` (docs/controller.md): the same with the
  built-in autopilot (``--builtin-weather FILE``);
* ``sweep`` (docs/ci.md): ``bench/bench_sweep.py``'s output and a sweep's ``summary.md`` (``--sweep FILE``);
* ``ardupilot_results``, ``ardupilot_lockstep`` (docs/ardupilot.md): ``bench/missions_campaign.py
  --autopilot ardupilot --md FILE`` (``--ardupilot FILE``) and ``bench/bench_ardupilot_lockstep.py``'s
  output (``--ardupilot-lockstep FILE``); ``ardupilot_derive`` (there): ``python -m sitl.ardupilot.derive``,
  run now (the tilt-wing's fixed-wing pitch moments and level trims with the front-rotor script).

    python bench/docs_figures.py [--px4 CAMPAIGN.md ...] [--builtin CAMPAIGN.md ...] [--lockstep LOCKSTEP.txt]
                                 [--fuzz FUZZ.txt] [--check]

``--check`` writes nothing and exits 1 when a block would change (the runs are deterministic on
one machine; another machine's round-off may move the last digit).
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ["run", "missions/tiltwing_transition_0_30.toml", "--out", "out/transition"]
BUILTIN = ("missions/tiltwing_transition_0_30.toml", "missions/tiltwing_transition_30_0.toml",
           "missions/tailsitter_hover_forward_hover.toml")


def _cli(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "import sys; from sitl.cli import main; sys.exit(main())", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=1800)


def quickstart() -> str:
    r = _cli(QUICKSTART)
    if r.returncode != 0:
        raise SystemExit(f"docs_figures: the quick start failed ({r.returncode}): {r.stderr.strip()}")
    return "```text\n" + r.stdout.rstrip("\n") + "\n```"


def _fmt(v, spec: str, unit: str = "") -> str:
    return "-" if v is None else f"{v:{spec}}{unit}"


def _table2(label: str, s: dict) -> list[str]:
    comp = s["paper_comparison"]
    rows = []
    for key, what, unit, spec in (("transition_time_s", "time to transition", "s", ".1f"),
                                  ("horizontal_distance_m", "horizontal distance", "m", ".0f"),
                                  ("transition_energy_mAh", "energy (eq. 40)", "mAh", ".0f")):
        c = comp[key]
        rel = "-" if c["relative_difference"] is None else f"{100 * c['relative_difference']:+.0f} %"
        rows.append(f"| {label} {what} | {c['paper']:.0f} {unit} | {_fmt(c['ours'], spec, ' ' + unit)} | {rel} |")
    rows.append(f"| {label} altitude error | about +-1 m | max {s['max_altitude_error_m']:.2f} m | |")
    return rows


def builtin() -> tuple[str, str]:
    """The built-in missions' table (docs/controller.md) and the Table 2 comparison (docs/tiltwing_transition.md)."""
    t2 = ["| quantity | paper | ours | difference |", "|---|---|---|---|"]
    rows = ["| scenario | transition | distance, m | energy, mAh (eq. 40) | max altitude error, m | altitude lost, m | "
            "pack charge used in the run, mAh | paper (Table 2) |", "|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for i, sc in enumerate(BUILTIN):
            out = Path(tmp) / str(i)
            r = _cli(["run", sc, "--out", str(out), "--quiet"])
            s = json.loads((out / "summary.json").read_text())
            if r.returncode != 0:
                raise SystemExit(f"docs_figures: {sc} failed ({r.returncode}): {s['message']}")
            comp = s.get("paper_comparison") or {}
            paper = ""
            if comp:
                t2 += _table2("0->30 m/s" if "0_30" in sc else "30->0 m/s", s)
                p = {k: comp[k]["paper"] for k in comp}
                paper = (f"{p['transition_time_s']:.0f} s, {p['horizontal_distance_m']:.0f} m, "
                         f"{p['transition_energy_mAh']:.0f} mAh")
            rows.append(f"| `{sc}` | {_fmt(s.get('transition_time_s'), '.1f', ' s')} | "
                        f"{_fmt(s.get('horizontal_distance_m'), '.0f')} | {_fmt(s.get('transition_energy_mAh'), '.0f')} | "
                        f"{_fmt(s.get('max_altitude_error_m'), '.2f')} | {_fmt(s.get('altitude_lost_m'), '.2f')} | "
                        f"{s['battery']['charge_used_mAh']:.0f} | {paper} |")
    return "\n".join(rows), "\n".join(t2)


def _campaign(path: Path) -> tuple[str, list[str]]:
    lines = path.read_text().splitlines()
    title = lines[0].strip()
    table = [ln for ln in lines if ln.startswith("|")]
    if len(table) < 3:
        raise SystemExit(f"docs_figures: {path} holds no table from bench/missions_campaign.py")
    return title, table


def px4_results(files: list[Path]) -> str:
    parts = []
    for f in files:
        title, table = _campaign(f)
        parts.append(f"{title}:\n\n" + "\n".join(table))
    return "\n\n".join(parts)


def px4_summary(files: list[Path]) -> str:
    """Passed runs per case and vehicle, one column per campaign."""
    cols, cells = [], {}
    for k, f in enumerate(files):
        title, table = _campaign(f)
        cols.append(title.split(",")[1].strip() if "," in title else title)
        head = [c.strip() for c in table[0].strip("|").split("|")]
        iv, ic, ip = head.index("vehicle"), head.index("case"), head.index("passed")
        for ln in table[2:]:
            c = [x.strip() for x in ln.strip("|").split("|")]
            cells.setdefault((c[iv], c[ic]), {})[k] = c[ip]
    rows = ["| vehicle | case | " + " | ".join(f"passed, {c}" for c in cols) + " |",
            "|---|---|" + "---|" * len(cols)]
    rows += [f"| {v} | {c} | " + " | ".join(p.get(k, "-") for k in range(len(cols))) + " |"
             for (v, c), p in sorted(cells.items())]
    return "\n".join(rows)


def sweep_summary(path: Path) -> str:
    """A sweep's summary.md: its title in bold, the statistics; the failed samples counted (the
    list stays in the file)."""
    text = path.read_text()
    head, _, failed = text.partition("\nFailed samples:")
    n_failed = sum(1 for ln in failed.splitlines() if ln.startswith("* "))
    first, _, rest = head.partition("\n")
    out = "**" + first.lstrip("# ").strip() + "**\n" + rest.rstrip("\n")
    return out + (f"\n\n{n_failed} samples failed (each listed, with its seed, in the sweep's summary.md)."
                  if n_failed else "")


def lockstep(path: Path) -> str:
    return "```text\n" + path.read_text().rstrip("\n") + "\n```"


def _derive(module: str, *args: str) -> str:
    r = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise SystemExit(f"docs_figures: {module} failed ({r.returncode}): {r.stderr.strip()}")
    return r.stdout.strip()


def ardupilot_derive() -> str:
    return "```text\n" + _derive("sitl.ardupilot.derive") + "\n```"


def px4_trims() -> str:
    """The fixed-wing level trims and their stall margins of both PX4 airframes (sitl.px4.derive)."""
    parts = []
    for v in ("tailsitter", "tiltwing"):
        lines = _derive("sitl.px4.derive", v).splitlines()
        k = next(i for i, ln in enumerate(lines) if ln.startswith("fixed-wing level trims"))
        trims = [ln for ln in lines[k + 1:] if ln.startswith("  ") and "m/s:" in ln]
        parts.append(f"{lines[0]}\n{lines[k]}\n" + "\n".join(trims))
    return "```text\n" + "\n\n".join(parts) + "\n```"


def replace_block(text: str, name: str, body: str) -> str:
    pat = re.compile(rf"(<!-- figures:{name} [^>]*-->\n)(.*?)\n?(<!-- /figures:{name} -->)", re.S)
    if not pat.search(text):
        raise SystemExit(f"docs_figures: no block '{name}' in the file")
    return pat.sub(lambda m: m.group(1) + body + "\n" + m.group(3), text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px4", type=Path, action="append", default=[], help="a table from bench/missions_campaign.py --md")
    ap.add_argument("--px4-weather", type=Path, action="append", default=[],
                    help="a table from bench/missions_campaign.py --wind/--turbulence --md (docs/px4.md)")
    ap.add_argument("--builtin", type=Path, action="append", default=[],
                    help="a table from bench/missions_campaign.py --autopilot builtin --md")
    ap.add_argument("--builtin-weather", type=Path, action="append", default=[],
                    help="a table from bench/missions_campaign.py --autopilot builtin --wind/--turbulence --md "
                         "(docs/controller.md)")
    ap.add_argument("--ardupilot", type=Path, action="append", default=[],
                    help="a table from bench/missions_campaign.py --autopilot ardupilot --md (docs/ardupilot.md)")
    ap.add_argument("--ardupilot-weather", type=Path, action="append", default=[],
                    help="a table from bench/missions_campaign.py --autopilot ardupilot --wind/--turbulence --md")
    ap.add_argument("--ardupilot-lockstep", type=Path, action="append", default=[],
                    help="the output of bench/bench_ardupilot_lockstep.py (docs/ardupilot.md)")
    ap.add_argument("--lockstep", type=Path, help="the output of bench/bench_px4_lockstep.py")
    ap.add_argument("--fuzz", type=Path, help="the output of bench/bench_fuzz.py (docs/benchmarks.md)")
    ap.add_argument("--sweep", type=Path, action="append", default=[],
                    help="the output of bench/bench_sweep.py, a sweep's summary.md (docs/ci.md)")
    ap.add_argument("--weather", type=Path, action="append", default=[],
                    help="a table from bench/bench_weather.py --md (docs/controller.md)")
    ap.add_argument("--no-runs", action="store_true", help="leave the quick start and built-in blocks alone")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a block would change")
    args = ap.parse_args()
    blocks: dict[str, dict[str, str]] = {"README.md": {}, "docs/controller.md": {}, "docs/px4.md": {},
                                         "docs/tiltwing_transition.md": {}, "docs/autopilot.md": {}, "docs/ci.md": {},
                                         "docs/ardupilot.md": {}, "docs/benchmarks.md": {}}
    if not args.no_runs:
        blocks["README.md"]["quickstart"] = quickstart()
        blocks["docs/controller.md"]["builtin"], blocks["docs/tiltwing_transition.md"]["table2"] = builtin()
    if args.px4:
        blocks["README.md"]["px4_summary"] = px4_summary(args.px4)
        blocks["docs/px4.md"]["px4_results"] = px4_results(args.px4)
    if args.px4_weather:
        blocks["docs/px4.md"]["px4_weather"] = px4_results(args.px4_weather)
    blocks["docs/px4.md"]["px4_trims"] = px4_trims()
    if args.builtin:
        blocks["README.md"]["builtin_summary"] = px4_summary(args.builtin)
        blocks["docs/autopilot.md"]["builtin_results"] = px4_results(args.builtin)
    if args.builtin_weather:
        blocks["docs/controller.md"]["builtin_weather"] = px4_results(args.builtin_weather)
    blocks["docs/ardupilot.md"]["ardupilot_derive"] = ardupilot_derive()
    if args.ardupilot:
        blocks["docs/ardupilot.md"]["ardupilot_results"] = px4_results(args.ardupilot)
    if args.ardupilot_weather:
        blocks["docs/ardupilot.md"]["ardupilot_weather"] = px4_results(args.ardupilot_weather)
    if args.ardupilot_lockstep:
        blocks["docs/ardupilot.md"]["ardupilot_lockstep"] = "\n\n".join(lockstep(f) for f in args.ardupilot_lockstep)
    if args.lockstep:
        blocks["docs/px4.md"]["lockstep"] = blocks["docs/benchmarks.md"]["lockstep"] = lockstep(args.lockstep)
    if args.fuzz:
        blocks["docs/benchmarks.md"]["fuzz"] = lockstep(args.fuzz)
    if args.weather:
        blocks["docs/controller.md"]["weather"] = "\n\n".join(f.read_text().rstrip("\n") for f in args.weather)
    if args.sweep:
        blocks["docs/ci.md"]["sweep"] = "\n\n".join(lockstep(f) if f.suffix != ".md" else sweep_summary(f)
                                                    for f in args.sweep)
    changed = []
    for rel, new in blocks.items():
        path = ROOT / rel
        text = path.read_text()
        out = text
        for name, body in new.items():
            out = replace_block(out, name, body)
        if out != text:
            changed.append(rel)
            if not args.check:
                path.write_text(out)
    print(("would change: " if args.check else "updated: ") + (", ".join(changed) or "nothing"))
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
