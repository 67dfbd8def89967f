"""``vtol-sitl`` command line.  Exit codes: 0 ok, 1 run failed, 2 bad input."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from vehicle_models.errors import ConfigError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vtol-sitl", description="VTOL SITL simulator and PX4 bridge")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scenario headless (log.csv, summary.json)")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--out", help="output directory (default: out/<scenario name>)")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return p


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import run_scenario
    from .scenario import load_scenario

    sc = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("out") / Path(args.scenario).stem
    interactive = sys.stderr.isatty() and not os.environ.get("CI") and not args.quiet
    res = run_scenario(sc, out, progress=interactive)
    s = res.summary
    if res.exit_code != 0:
        print(f"vtol-sitl: run failed: {res.message}", file=sys.stderr)
    if not args.quiet:
        f = s["final"]
        print(f"{s['vehicle']}: {s['simulated_s']:.3f} s simulated in {s['wall_time_s']:.2f} s "
              f"({s['real_time_factor'] or 0:.0f}x real time), {s['steps']} steps")
        if f:
            print(f"  final NED [{f['north_m']:.3f}, {f['east_m']:.3f}, {f['down_m']:.3f}] m, "
                  f"pitch {f['pitch_deg']:.1f} deg, airspeed {f['airspeed_m_s']:.2f} m/s, "
                  f"energy {f['energy_mAh']:.1f} mAh")
        print(f"  {'ok' if s['ok'] else 'FAILED'}: log {out / 'log.csv'}, summary {out / 'summary.json'}")
    return res.exit_code


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.cmd == "run":
            return _cmd_run(args)
    except ConfigError as e:
        print(f"vtol-sitl: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"vtol-sitl: error: {e.filename or ''}: {e.strerror}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
