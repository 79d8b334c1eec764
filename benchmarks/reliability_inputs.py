"""Hostile inputs of the three commands and the library, run against one checkout.

    python benchmarks/reliability_inputs.py ROOT > outcomes.json

ROOT is a source tree of this project (the current one, or an older commit unpacked with
``git archive COMMIT | tar -x -C DIR``); its packages are imported instead of the installed
ones. Each input runs in a process of its own, ended after ``RELIABILITY_TIMEOUT`` seconds
(45) or 3 GiB of resident memory, and is classed as: a named one-line error with status 2
(what each input should give; the committed eps1 results are the one input to accept), an
unnamed or misleading error, a Python traceback, silently accepted, or a hang / time or
memory bomb accepted. Ctrl-C at 0.5 s, 2 s and 8 s of a uvms-sim run should give one line
and status 130. Prints a JSON list (name, class, outcome, seconds, status, the end of
standard error); one line per input goes to standard error as it finishes.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(sys.argv[1]).resolve()
PY = sys.executable
T = float(os.environ.get("RELIABILITY_TIMEOUT", "45"))
RSS_CAP = 3 * 2**30

BOOT = r"""
import sys, json
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower() and "editable" not in type(f).__module__.lower()]
sys.path.insert(0, sys.argv[1])
mode, payload = sys.argv[2], json.loads(sys.argv[3])
if mode == "cli":
    prog, argv = payload
    sys.argv = [prog] + argv
    mod = {"uvms-sim": "uvms_jax.cli.sim", "uvms-sweep": "sweeps.cli", "uvms-tune": "tuning.cli"}[prog]
    import importlib
    m = importlib.import_module(mod)
    sys.exit(m.main())
else:
    import jax
    jax.config.update("jax_enable_x64", True)
    ns = {}
    try:
        exec(payload, ns)
        print("ACCEPTED")
    except ValueError as e:
        print(str(e), file=sys.stderr)
        sys.exit(2)
"""

tmp = Path(tempfile.mkdtemp(prefix="reliability_inputs_"))
os.mkfifo(tmp / "fifo.toml")
(tmp / "bin.toml").write_bytes(bytes(range(256)))
(tmp / "tune3.toml").write_text("tune = 3\n")
(tmp / "dist3.toml").write_text("distributions = 3\n")
(tmp / "eps1.toml").write_text("[study]\nrecord_dt = 1e-5\ndt_max = 1e-5\ndt_choices = [1e-5]\n")
bomb = tmp / "bomb"
bomb.mkdir()
with zipfile.ZipFile(bomb / "big.npz", "w") as zf:
    with zf.open("x.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (10**9,)})
        f.write(b"\0" * 8)
(tmp / "fifo_res").mkdir()
os.mkfifo(tmp / "fifo_res" / "x.npz")
(tmp / "notzip").mkdir()
(tmp / "notzip" / "x.npz").write_text("hello")

SIM = ["--cases", "1", "--duration", "1", "--dt", "0.01", "--no-figures", "--quiet", "--no-cache"]
SW = ["--n", "4", "--cases", "4", "--duration", "1", "--dt", "0.01", "--quiet", "--no-figures", "--no-cache"]


def out(name):
    return str(tmp / f"o_{name}")


CASES = [
    # name, class, mode, payload
    (
        "--sensor-delay 1e9",
        "size",
        "cli",
        ["uvms-sim", [*SIM, "--control-rate", "100", "--sensor-delay", "1000000000", "--out", out("sd")]],
    ),
    ("--dt 1e-9", "size", "cli", ["uvms-sim", [*SIM[:4], "--dt", "1e-9", "--quiet", "--no-cache", "--out", out("dt9")]]),
    ("--dt 5e-324 (uvms-sim)", "edge", "cli", ["uvms-sim", [*SIM[:4], "--dt", "5e-324", "--quiet", "--out", out("dt324")]]),
    ("--dt 1e-300 (uvms-sim)", "edge", "cli", ["uvms-sim", [*SIM[:4], "--dt", "1e-300", "--quiet", "--out", out("dt300")]]),
    ("--dt 5e-324 (uvms-sweep)", "edge", "cli", ["uvms-sweep", [*SW[:6], "--dt", "5e-324", "--quiet", "--out", out("swdt")]]),
    ("--train-dt 5e-324 (uvms-tune)", "edge", "cli", ["uvms-tune", ["--train-dt", "5e-324", "--quiet", "--out", out("tudt")]]),
    ("--config /dev/zero", "size", "cli", ["uvms-sim", [*SIM, "--config", "/dev/zero", "--out", out("zero")]]),
    ("--config FIFO", "size", "cli", ["uvms-sim", [*SIM, "--config", str(tmp / "fifo.toml"), "--out", out("fifo")]]),
    ("--config binary", "edge", "cli", ["uvms-sim", [*SIM, "--config", str(tmp / "bin.toml"), "--out", out("bin")]]),
    ("--out of 300 characters", "edge", "cli", ["uvms-sim", [*SIM, "--out", str(tmp / ("x" * 300))]]),
    (
        "--control-rate 100 --sensor-delay 1000, 1 s",
        "silent",
        "cli",
        ["uvms-sim", [*SIM, "--control-rate", "100", "--sensor-delay", "1000", "--out", out("sd1000")]],
    ),
    ("uvms-tune --train-duration 1e8", "size", "cli", ["uvms-tune", ["--train-duration", "1e8", "--quiet", "--out", out("td")]]),
    ("uvms-tune --eval-duration 1e8", "size", "cli", ["uvms-tune", ["--eval-duration", "1e8", "--quiet", "--out", out("ed")]]),
    ("uvms-tune --batch 1e8", "size", "cli", ["uvms-tune", ["--batch", "100000000", "--quiet", "--out", out("tb")]]),
    ("uvms-tune [tune] = 3", "edge", "cli", ["uvms-tune", ["--config", str(tmp / "tune3.toml"), "--quiet", "--out", out("t3")]]),
    ("uvms-sweep --chunk 1e8", "size", "cli", ["uvms-sweep", [*SW, "--chunk", "100000000", "--out", out("ch")]]),
    ("uvms-sweep --grid rho1=1:2:1e9", "size", "cli", ["uvms-sweep", [*SW, "--grid", "rho1=1:2:1000000000", "--out", out("g9")]]),
    (
        "uvms-sweep grid of 1e10 points",
        "size",
        "cli",
        ["uvms-sweep", [*SW, "--grid", "rho1=1:2:100000", "c1=1:2:100000", "--out", out("g10")]],
    ),
    ("uvms-sweep [distributions] = 3", "edge", "cli", ["uvms-sweep", [*SW, "--config", str(tmp / "dist3.toml"), "--out", out("d3")]]),
    (
        "simulate(duration=1e9)",
        "size",
        "lib",
        "import uvms_jax as uv\nuv.simulate(uv.SimConfig(duration=1e9, dt=0.005), uv.paper_scenario(uv.paper_params()), uv.paper_gains(), uv.paper_clik_gains())",
    ),
    ("eps1 study record_dt = 1e-5", "size", "lib", f"from sweeps.eps1_study import load_study\nload_study({str(tmp / 'eps1.toml')!r})"),
    ("load_results: NPZ header of 8 GB", "size", "lib", f"import uvms_jax as uv\nuv.load_results({str(bomb)!r})"),
    ("load_results: FIFO x.npz", "damaged", "lib", f"import uvms_jax as uv\nuv.load_results({str(tmp / 'fifo_res')!r})"),
    ("load_results: not a zip", "damaged", "lib", f"import uvms_jax as uv\nuv.load_results({str(tmp / 'notzip')!r})"),
    (
        "sweep chunk: E_ee 1 row of 2",
        "damaged",
        "lib",
        "import numpy as np\nfrom sweeps.run import Sweep, check_folder, chunk_path\n"
        f"sw = Sweep.from_args(2, chunk=2, cases=(4,), duration=1.0, dt=0.01, mesh=None)\nout = {str(tmp / 'chunk1')!r}\n"
        "p = chunk_path(out, 4, 0); p.parent.mkdir(parents=True, exist_ok=True)\n"
        "g = dict(E_ee=np.ones((1, 6)), E_tau=np.ones((2, 10)), E_d=np.ones((2, 10)), settling=np.ones((2, 6)), chattering=np.ones((2, 10)), health_diverged=np.zeros(2, bool), health_fail_time=np.zeros(2), health_fail_index=np.zeros(2, int), index=np.arange(2))\n"
        "np.savez(p, _key=np.asarray(sw.chunk_key(4)), **g)\ncheck_folder(sw, out)",
    ),
    (
        "sweep chunk: a field missing",
        "damaged",
        "lib",
        "import numpy as np\nfrom sweeps.run import Sweep, check_folder, chunk_path, run_sweep\n"
        f"sw = Sweep.from_args(2, chunk=2, cases=(4,), duration=1.0, dt=0.01, mesh=None)\nout = {str(tmp / 'chunk2')!r}\n"
        "p = chunk_path(out, 4, 0); p.parent.mkdir(parents=True, exist_ok=True)\n"
        "g = dict(E_ee=np.ones((2, 6)), E_tau=np.ones((2, 10)), settling=np.ones((2, 6)), chattering=np.ones((2, 10)), health_diverged=np.zeros(2, bool), health_fail_time=np.zeros(2), health_fail_index=np.zeros(2, int), index=np.arange(2))\n"
        "np.savez(p, _key=np.asarray(sw.chunk_key(4)), **g)\nrun_sweep(sw, out, figures=False, progress=False)",
    ),
    (
        "committed eps1 results vs committed eps1.toml",
        "silent",
        "lib",
        "from pathlib import Path\nfrom sweeps import eps1_study as e\n"
        f"root = Path({str(ROOT)!r})\ncfg = e.load_study(root / 'sweeps/studies/eps1.toml')\nout = root / 'sweeps/studies/results'\n"
        "e.check_folder(cfg, out)\nbad = [b for b in e.plan(cfg) if e._read_point(e._point_path(out, b), e._point_key(cfg, b), *( (cfg, b) if e._read_point.__code__.co_argcount > 2 else ())) is None]\n"
        "assert not bad, bad\nraise ValueError('ACCEPTED-OK')",
    ),
]

# What a good refusal names (any one needle list must all be present).
NEEDLES = {
    "--sensor-delay 1e9": ["sensor_delay"],
    "--dt 1e-9": ["dt", "steps"],
    "--dt 5e-324 (uvms-sim)": ["dt", "steps"],
    "--dt 1e-300 (uvms-sim)": ["dt", "steps"],
    "--dt 5e-324 (uvms-sweep)": ["dt", "steps"],
    "--train-dt 5e-324 (uvms-tune)": ["dt"],
    "--config /dev/zero": ["--config", "/dev/zero"],
    "--config FIFO": ["--config", "fifo.toml"],
    "--config binary": ["--config", "bin.toml"],
    "--out of 300 characters": ["--out"],
    "--control-rate 100 --sensor-delay 1000, 1 s": ["sensor_delay"],
    "uvms-tune --train-duration 1e8": ["train-duration"],
    "uvms-tune --eval-duration 1e8": ["eval-duration"],
    "uvms-tune --batch 1e8": ["batch"],
    "uvms-tune [tune] = 3": ["tune3.toml", "[tune]"],
    "uvms-sweep --chunk 1e8": ["chunk"],
    "uvms-sweep --grid rho1=1:2:1e9": ["rho1"],
    "uvms-sweep grid of 1e10 points": ["grid"],
    "uvms-sweep [distributions] = 3": ["dist3.toml", "[distributions]"],
    "simulate(duration=1e9)": ["duration"],
    "eps1 study record_dt = 1e-5": ["record_dt"],
    "load_results: NPZ header of 8 GB": ["big.npz"],
    "load_results: FIFO x.npz": ["x.npz"],
    "load_results: not a zip": ["x.npz"],
    "sweep chunk: E_ee 1 row of 2": ["case4_chunk0000.npz", "damaged"],
    "sweep chunk: a field missing": ["case4_chunk0000.npz", "damaged"],
    "committed eps1 results vs committed eps1.toml": ["ACCEPTED-OK"],
}


def rss(pid):
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return 0
    return 0


def run(mode, payload, sigint_at=None):
    p = subprocess.Popen(
        [PY, "-c", BOOT, str(ROOT), mode, json.dumps(payload)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    t0 = time.time()
    killed = None
    sent = False
    while p.poll() is None:
        el = time.time() - t0
        if sigint_at is not None and not sent and el >= sigint_at:
            p.send_signal(signal.SIGINT)
            sent = True
        if el > T:
            killed = "timeout"
        elif rss(p.pid) > RSS_CAP:
            killed = "memory"
        if killed:
            os.killpg(p.pid, signal.SIGKILL)
            break
        time.sleep(0.05)
    o, e = p.communicate()
    return p.returncode, o, e, time.time() - t0, killed


def classify(name, rc, o, e, killed):
    if killed:
        return "hang, or a time or memory bomb accepted"
    if "Traceback (most recent call last)" in e:
        return "Python traceback"
    if name.startswith("committed eps1"):
        return "named one-line error, exit 2, before compiling" if "ACCEPTED-OK" in e else "unnamed or misleading error"
    if rc == 0 or "ACCEPTED" in o:
        return "silently accepted"
    lines = [x for x in e.strip().splitlines() if x.strip()]
    if rc == 2 and len(lines) == 1 and all(n in lines[0] for n in NEEDLES[name]):
        return "named one-line error, exit 2, before compiling"
    return "unnamed or misleading error"


res = []
for name, cls, mode, payload in CASES:
    rc, o, e, dt, killed = run(mode, payload)
    res.append(
        {"name": name, "class": cls, "outcome": classify(name, rc, o, e, killed), "s": round(dt, 1), "rc": rc, "err": e.strip()[-300:]}
    )
    print(json.dumps(res[-1]), file=sys.stderr, flush=True)
for at in (0.5, 2.0, 8.0):
    rc, o, e, dt, killed = run("cli", ["uvms-sim", [*SIM, "--out", out(f"int{at}")]], sigint_at=at)
    lines = [x for x in e.strip().splitlines() if x.strip()]
    ok = rc == 130 and len(lines) == 1 and "interrupted" in lines[0]
    outcome = (
        "one line, exit 130"
        if ok
        else (
            "hang, or a time or memory bomb accepted"
            if killed
            else ("Python traceback" if "Traceback" in e else f"rc {rc}, {len(lines)} lines")
        )
    )
    if "Exception ignored" in e:
        outcome += " (Exception ignored printed)"
    res.append(
        {"name": f"Ctrl-C at {at} s", "class": "interrupt", "outcome": outcome, "s": round(dt, 1), "rc": rc, "err": e.strip()[-300:]}
    )
    print(json.dumps(res[-1]), file=sys.stderr, flush=True)
print(json.dumps(res))
