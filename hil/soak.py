"""The soak run of the live lab: one broker and one gateway for a long time, the rig driving
them in segments. ``python -m vdyn.hil.soak --duration 3600 --segment 300 --json``
(``make soak``).

Each segment is one ``vdyn rig`` run (a new seed, the same scenario) against the same gateway
process; between segments the rig simulates the next one while the gateway idles (its inputs go
stale, as on a car that stops). After each segment the gateway's RSS and CPU time are read from
/proc, and the rig's figures kept: cycles answered, missed cycles (the service's), the rig's own
late sends, gateway latency p50 / p99 / max. The report: per segment a line on stderr, and with
``--json`` one object with the segments and the totals (RSS growth from the first segment's end
to the last, MB; missed cycles; worst latency). Exit 1 when the gateway died, a rig failed, or
the RSS grew more than ``--max-growth`` MB.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from vdyn.gateway.rt import proc_usage
from vdyn.hil.demo import Lab

from vdyn.extras import require


def _segment(lab: Lab, scenario: str, duration: float, seed: int) -> dict[str, Any]:
    rig = lab.vdyn(["rig", scenario, "--config", str(lab.config), "--duration", str(duration),
                    "--seed", str(seed), "--priority", str(lab.rig_priority), "--json"])
    out, _ = rig.communicate(timeout=duration + 600)
    if rig.returncode != 0:
        return {"error": lab.errors("rig")[-300:]}
    res = json.loads(out.strip().splitlines()[-1])
    lat = res.get("gateway_latency_us", {})
    return {"cycles_sent": res.get("cycles_sent"), "answered_share": res.get("answered_share"),
            "missed_cycles": res.get("missed_cycles"), "missed_sends": res.get("missed_sends"),
            "missed_while_rig_held": res.get("missed_while_rig_held"),
            "latency_us": {k: lat.get(k) for k in ("p50", "p99", "max")}}


def soak(scenario: str, duration: float, segment: float) -> dict[str, Any]:
    segments: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="vdyn-soak-") as tmp, Lab(Path(tmp)) as lab:
        lab.start_broker()
        lab.write_config()
        lab.start_gateway()
        t0 = time.monotonic()  # from READY=1: the first start compiles the filters
        seed = 1000
        while time.monotonic() - t0 < duration:
            seg = _segment(lab, scenario, min(segment, duration), seed)
            alive = lab.gateway.poll() is None
            seg.update(seed=seed, elapsed_s=round(time.monotonic() - t0, 1), gateway_alive=alive)
            if alive:
                seg.update(proc_usage(lab.gateway.pid))
            segments.append(seg)
            print(f"vdyn soak: {json.dumps(seg)}", file=sys.stderr, flush=True)
            if not alive or "error" in seg:
                break
            seed += 1
        summary = lab.stop_gateway() if lab.gateway.poll() is None else {}
    rss = [s["rss_mb"] for s in segments if "rss_mb" in s]
    done = [s for s in segments if "error" not in s]
    return {
        "scenario": scenario, "segments": segments, "wall_s": round(time.monotonic() - t0, 1),
        "rss_first_mb": rss[0] if rss else None, "rss_last_mb": rss[-1] if rss else None,
        "rss_growth_mb": round(rss[-1] - rss[0], 1) if rss else None,
        "peak_rss_mb": max((s.get("peak_rss_mb", 0.0) for s in segments), default=None),
        "cycles_sent": sum(s["cycles_sent"] or 0 for s in done),
        "missed_cycles": sum(s["missed_cycles"] or 0 for s in done),
        "missed_sends": sum(s["missed_sends"] or 0 for s in done),
        "latency_max_us": max((s["latency_us"]["max"] or 0 for s in done), default=None),
        "latency_p99_worst_us": max((s["latency_us"]["p99"] or 0 for s in done), default=None),
        "gateway_summary": {k: summary.get(k) for k in ("cycles", "reconnects", "latency_us")},
        "failed": not done or any("error" in s or not s["gateway_alive"] for s in segments),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vdyn.hil.soak", description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="iso-b-20")
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds (default 3600)")
    ap.add_argument("--segment", type=float, default=300.0, help="seconds per rig run")
    ap.add_argument("--max-growth", type=float, default=20.0, help="MB of RSS growth allowed")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    require("can_remote", "the soak run")
    report = soak(args.scenario, args.duration, args.segment)
    if args.json:
        print(json.dumps(report, indent=2))
    grew = (report["rss_growth_mb"] or 0.0) > args.max_growth
    if report["failed"] or grew:
        print(f"vdyn soak: failed (gateway or rig failed: {report['failed']}, RSS growth "
              f"{report['rss_growth_mb']} MB > {args.max_growth}: {grew})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
