"""Write tests/data/tables_reference.json from the tables.json of a default ``uvms-sim`` run.

    .venv/bin/uvms-sim --out /tmp/ref_tables --no-figures
    .venv/bin/python tests/data/make_reference.py /tmp/ref_tables/tables.json --commit "$(git rev-parse --short HEAD)"

Keeps what `tests/test_tables.py` compares (Tables 5-7, the settling times and the
chattering indices of the four cases) and a header with the settings that produced them.
Refuses a tables.json whose run was not the default job (all four cases, 50 s, RK4 at
2.5 ms, samples every 0.05 s, the (10, 50] s window, float64): the test runs that job.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

OUT = Path(__file__).with_name("tables_reference.json")
KEYS = ("table5", "table6", "table7", "settling_time", "chattering")
CASES = ["case1", "case2", "case3", "case4"]


def cpu_name() -> str:
    """The CPU's model name (Linux), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def reference(doc: dict, commit: str) -> dict:
    """The reference document of a default job's tables.json `doc`.

    **Raises:** ``ValueError`` naming the setting when the run was not the default job."""
    import jax

    from uvms_jax.simulation import SimConfig, metrics_window

    sim = doc["config"]["simulation"]
    d = SimConfig()
    expect = {
        "cases": [1, 2, 3, 4],
        "duration": d.duration,
        "dt": d.dt,
        "record_dt": d.record_dt,
        "clik_method": d.clik_method,
        "sat_mode": d.sat_mode,
        "dynamics_method": d.dynamics_method,
    }
    for k, v in expect.items():
        if sim.get(k) != v:
            raise ValueError(f"tables.json: [simulation] {k} = {sim.get(k)!r}, the default job has {v!r}")
    for k in ("control_rate", "sensor_delay"):
        if k in sim:
            raise ValueError(f"tables.json: [simulation] {k} = {sim[k]!r}: the default job is the continuous loop")
    if doc.get("preset") is not None:
        raise ValueError(f"tables.json: preset = {doc['preset']!r}: the default job is the paper's model")
    if doc["precision"] != "float64" or list(doc["window"]) != list(metrics_window(d.duration)):
        raise ValueError(
            f"tables.json: precision {doc['precision']}, window {doc['window']}: expected float64, {list(metrics_window(50.0))}"
        )
    if doc.get("diverged"):
        raise ValueError(f"tables.json: diverged cases {sorted(doc['diverged'])}")
    header = {
        "commit": commit,
        "command": "uvms-sim --out DIR --no-figures",
        "duration": sim["duration"],
        "dt": sim["dt"],
        "record_dt": sim["record_dt"],
        "window": list(doc["window"]),
        "precision": doc["precision"],
        "jax": jax.__version__,
        "cpu": cpu_name(),
    }
    body = {k: {c: doc[k][c] for c in CASES} for k in KEYS}
    return {"header": header, **body}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tables", type=Path, help="tables.json of `uvms-sim --out DIR --no-figures` (the defaults)")
    ap.add_argument("--commit", required=True, help="the commit whose library code produced it")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    try:
        ref = reference(json.loads(args.tables.read_text()), args.commit)
    except (OSError, ValueError, KeyError) as e:
        print(f"make_reference: error: {e}", file=sys.stderr)
        return 2
    args.out.write_text(json.dumps(ref, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
