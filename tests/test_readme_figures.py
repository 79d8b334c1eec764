"""The documentation's figures from the studies that take minutes or hours against the
committed results files they come from; nothing is simulated here.

Each test locates its sentence or table row in the pages (README.md and docs/*.md, where
the studies are written up), parses the numbers and asserts
that every one is the file's value at the precision the README prints it (the file's value
is within half a unit of the last printed digit), so that changing a figure in the README or
regenerating a results file without updating the other fails. Bounds the README states as
bounds ("below 1 %", "at most 2 %") are asserted as bounds. The files:

- the eps1 study, ``sweeps/studies/results/`` (``eps1_study.csv``, ``match.csv``,
  ``step_halving.csv``, ``study_config.json``, ``points/``);
- the default tuning run, ``tuning/results/`` (``before_after_case4.json``,
  ``tuned_gains_case4.toml``);
- the preset's table, ``sweeps/results/preset_case4/ALLOCATION/tables.json`` (what
  ``uvms-sim --preset bluerov2-alpha5 --allocation ALLOCATION`` writes);
- the current study, ``sweeps/studies/results/current/`` and ``current_tuned/``;
- the MuJoCo model check of the benchmark run, ``benchmarks/results.json``.
"""

import ast
import csv
import json
import math
import re
import tomllib
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = (README, *sorted((ROOT / "docs").glob("*.md")))
EPS1 = ROOT / "sweeps" / "studies" / "results"
TUNING = ROOT / "tuning" / "results"
PRESET = ROOT / "sweeps" / "results" / "preset_case4"
CURRENT = {"current": EPS1 / "current", "current_tuned": EPS1 / "current_tuned"}
EE = ("x", "y", "z", "phi", "theta", "psi")
NUM = r"[-+]?\d[\d.]*(?:e[-+]?\d+)?"  # a number as the README prints it


# ------------------------------------------------------------------------------ reading
def _section(heading: str) -> str:
    """The text under `heading` (a whole line, e.g. ``### The integration step``) in the one
    page of `PAGES` that has it, up to the next heading of the same or a higher level (a
    line in a code block is none)."""
    found = [p for p in PAGES if heading in p.read_text().splitlines()]
    assert len(found) == 1, f"the heading {heading!r} is on {len(found)} pages: {[p.name for p in found]}"
    lines = found[0].read_text().splitlines()
    start = lines.index(heading)
    level = len(heading) - len(heading.lstrip("#"))
    fenced = False
    for end in range(start + 1, len(lines)):
        fenced ^= lines[end].startswith("```")
        if not fenced and re.match(rf"#{{1,{level}}} ", lines[end]):
            break
    else:
        end = len(lines)
    return "\n".join(lines[start + 1 : end])


def _find(pattern: str, text: str) -> re.Match:
    """`pattern` in `text` with its line breaks and runs of spaces read as one space."""
    m = re.search(pattern, " ".join(text.split()))
    assert m, f"no sentence matching {pattern!r}"
    return m


def _table(text: str, header_start: str) -> list[list[str]]:
    """The cells of the markdown table whose header row starts with `header_start`: the
    header row first, the separator row left out."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[i:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not all(set(c) <= set("-: ") for c in cells):
            rows.append(cells)
    return rows


def _csv(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _col(row: dict, name: str) -> float:
    """A CSV column by its name without the unit: ``E_x`` for ``E_x [m]``."""
    (key,) = [k for k in row if k.split(" [")[0] == name]
    return float(row[key])


# ------------------------------------------------------------------------------ precision
def _half_unit(printed: str) -> float:
    """Half a unit of the last digit of `printed` ("0.84" -> 0.005, "1.129e4" -> 0.5, "30" -> 0.5)."""
    d = Decimal(printed.lstrip("+"))
    return float(Decimal(5).scaleb(d.as_tuple().exponent - 1))


def agrees(printed: str, value: float) -> bool:
    """Whether `value` rounds to `printed` at its printed precision (an explicit sign must be
    the value's: "+0.0" is a value in [0, 0.05], "-0.0" one in [-0.05, 0])."""
    if not math.isfinite(value):
        return False
    if printed.startswith("+") and value < 0 or printed.startswith("-") and value > 0:
        return False
    return abs(value - float(printed)) <= _half_unit(printed) * (1 + 1e-9)


def _check(printed: str, value: float, what: str) -> None:
    assert agrees(printed, value), f"{what}: the README prints {printed}, the results file holds {value:.6g}"


def test_agrees_is_the_printed_precision():
    assert agrees("0.84", 0.8436) and not agrees("0.84", 0.8451) and not agrees("0.85", 0.8436)
    assert agrees("1.129e4", 11288.6) and not agrees("1.129e4", 11295.1)
    assert agrees("5.4e-6", 5.37e-6) and not agrees("5e-6", 5.6e-6) and agrees("1e-05", 1.2e-5)
    assert agrees("+0.0", 1.5e-4) and not agrees("+0.0", -1.5e-4) and not agrees("+0.0", 0.06)
    assert agrees("-85.1", -85.09) and not agrees("-85.1", 85.09) and agrees("30", 29.53) and not agrees("30", 29.4)


# ------------------------------------------------------------------------------ eps1 study
GAP = "### The gap to Tables 5 and 7: eps1 and the step"


@pytest.fixture(scope="module")
def eps1():
    rows = _csv(EPS1 / "eps1_study.csv")
    for r in rows:
        r["eps1"], r["dt"], r["case"] = float(r["eps1 [m/s or rad/s]"]), float(r["dt [s]"]), int(r["case"])
        r["finest"] = r["finest"] == "True"
    cfg = json.loads((EPS1 / "study_config.json").read_text())
    match = _csv(EPS1 / "match.csv")
    for m in match:
        m["case"] = int(m["case"])
    return {"rows": rows, "cfg": cfg, "match": match, "halving": _csv(EPS1 / "step_halving.csv"), "text": _section(GAP)}


def _finest(eps1, mode="paper"):
    return [r for r in eps1["rows"] if r["sat_mode"] == mode and r["finest"]]


def _paper_value(eps1, case, entry):
    m = [m for m in eps1["match"] if m["case"] == case and m["entry"] == entry and m["sat_mode"] == "paper"]
    return float(m[0]["paper [unit]"]) if m else None


def test_eps1_values_steps_and_batches(eps1):
    """The eps1 values, the sat variants, the step of each eps1 and the number of compiled
    batches the README names are those of the study's configuration and its CSV."""
    cfg, text = eps1["cfg"], eps1["text"]
    paper = np.asarray(cfg["mode_eps1"]["paper"])
    m = _find(rf"eps1 log-spaced from ({NUM}) down to ({NUM}) \((\d+) values\)", text)
    _check(m[1], paper.max(), "largest eps1")
    _check(m[2], paper.min(), "smallest eps1")
    assert int(m[3]) == len(paper) and cfg["study"]["eps1"] == cfg["mode_eps1"]["paper"]
    np.testing.assert_allclose(np.diff(np.log(paper)), np.log(paper[1] / paper[0]), rtol=1e-9)  # log-spaced
    assert cfg["sat_modes"] == {"paper": [1, 2, 3, 4], "continuous": [4]}  # "every case ..., case 4 also ..."
    m = _find(r"continuous sat \(tanh\(z/eps1\) everywhere, at ([^)]*)\)", text)
    printed = re.split(r", | and ", m[1])
    cont = sorted(cfg["mode_eps1"]["continuous"], reverse=True)
    assert len(printed) == len(cont)
    for p, v in zip(printed, cont):
        _check(p, v, "eps1 of the continuous sat")
    # "The 28 compiled batches": one point file per batch, one per (sat, case, step) of the CSV
    m = _find(r"The (\d+) compiled batches", text)
    assert int(m[1]) == len(list((EPS1 / "points").glob("*.npz"))) == len({(r["sat_mode"], r["case"], r["dt"]) for r in eps1["rows"]})
    m = _find(rf"\(\|d_dot\| = ({NUM}) m/s\^3\)", text)
    _check(m[1], cfg["study"]["d_dot"], "|d_dot|")
    m = _find(
        rf"The study therefore takes ({NUM}) h_max, rounded down to ({NUM}) ms / 2\^k \(capped at the default ({NUM}) ms\): (.*?)\. At eps1",
        text,
    )
    _check(m[1], cfg["study"]["safety"], "safety")
    _check(m[2], 1e3 * cfg["study"]["dt_max"], "dt_max")
    _check(m[3], 1e3 * cfg["study"]["dt_max"], "dt_max")
    pairs = re.findall(rf"({NUM}) ms at (?:eps1 = )?({NUM})(?: and ({NUM}))?", m[4])
    seen = set()
    for dt_ms, *es in pairs:
        for e in filter(None, es):
            (value,) = [v for v in paper if agrees(e, v)]
            seen.add(value)
            steps = {
                r["dt"]
                for r in eps1["rows"]
                if r["sat_mode"] == "paper" and r["role"] == "sweep" and math.isclose(r["eps1"], value, rel_tol=1e-9)
            }
            assert len(steps) == 1, steps  # the same step for every case
            _check(dt_ms, 1e3 * steps.pop(), f"step at eps1 = {e}")
    assert seen == set(paper)


def test_eps1_002_gives_tables_5_and_7(eps1):
    """ "At eps1 = 0.02 the study gives the Tables 5 and 7 printed above, to within one unit in
    the fourth digit": the study's values rounded to four digits against the README's tables
    (ours), and the paper's values beside them against those the study compared with."""
    m = _find(rf"At eps1 = ({NUM}) the study gives the Tables 5 and 7 printed above, to within one unit in the fourth digit", eps1["text"])
    e0 = float(m[1])
    results = _section("## Results: our Tables 5-7 beside the paper's")
    n = 0
    for title, entries in (("**Table 5** (x 1e-3 m, rad)", [f"E_{k}" for k in EE]), ("**Table 7**", [f"E_d{i}" for i in range(1, 11)])):
        part = results[results.index(title) :]
        table = _table(part, "| | case 1 |")
        assert table[0][1:] == [f"case {c}" for c in (1, 2, 3, 4)]
        assert [r[0] for r in table[1:]] == entries
        for row in table[1:]:
            for case, cell in zip((1, 2, 3, 4), row[1:]):
                ours, paper = (s.strip() for s in cell.split(" / "))
                (r,) = [r for r in _finest(eps1) if r["case"] == case and r["eps1"] == e0]
                v = 1e3 * _col(r, row[0])
                unit = 10.0 ** (math.floor(math.log10(abs(v))) - 3)
                assert abs(float(f"{v:.4g}") - float(ours)) <= unit * (1 + 1e-9), (case, row[0], ours, v)
                pv = _paper_value(eps1, case, row[0])
                assert (paper == "-") == (pv is None), (case, row[0])
                if pv is not None:
                    _check(paper, 1e3 * pv, f"paper's case {case} {row[0]}")
                n += 1
    assert n == 4 * 16


def test_step_halving_table(eps1):
    """The step-halving table (rows, steps, worst changes and their entries, which case was
    refined again) is ``step_halving.csv``; every case is below the study's tolerance at its
    finest step, and the tables use that step."""
    text, halving = eps1["text"], eps1["halving"]
    m = _find(rf"\*\*Step-halving check at eps1 = ({NUM})\*\*", text)
    _check(m[1], min(eps1["cfg"]["mode_eps1"]["paper"]), "eps1 of the halving check")
    table = _table(text, "| case | step -> half |")[1:]
    assert len(table) == len(halving)
    for row, h in zip(table, halving):
        case, steps, t5, t7 = row
        assert int(case) == int(h["case"]) and h["sat_mode"] == "paper"
        a, b = re.fullmatch(rf"({NUM}) -> ({NUM}) ms", steps).groups()
        _check(a, 1e3 * float(h["dt [s]"]), "step")
        _check(b, 1e3 * float(h["dt_half [s]"]), "half step")
        p5, e5 = re.fullmatch(rf"({NUM}) % \((E_\w+)\)", t5).groups()
        _check(p5, 100 * float(h["worst_table5 [-]"]), f"case {case} Table 5 change")
        assert e5 == h["worst_table5_entry"]
        bold, p7, e7, again = re.fullmatch(rf"(\*\*)?({NUM}) %(?:\*\*)? \((E_\w+)\)(: refined again)?", t7).groups()
        _check(p7, 100 * float(h["worst_table7 [-]"]), f"case {case} Table 7 change")
        assert e7 == h["worst_table7_entry"]
        assert (bold is not None) == (again is not None) == (h["passed"] == "False"), row
    m = _find(rf"Every case is below ({NUM}) % at its finest step", text)
    tol = eps1["cfg"]["study"]["step_tolerance"]
    _check(m[1], 100 * tol, "step tolerance")
    for case in (1, 2, 3, 4):
        last = [h for h in halving if int(h["case"]) == case][-1]
        assert last["passed"] == "True" and max(float(last["worst_table5 [-]"]), float(last["worst_table7 [-]"])) < tol
    m = _find(rf"The tables use each point's finest step \(({NUM}) ms for case 2 at ({NUM}), ({NUM}) ms for the others\)", text)
    for r in _finest(eps1):
        if agrees(m[2], r["eps1"]):
            _check(m[1] if r["case"] == 2 else m[3], 1e3 * r["dt"], f"finest step of case {r['case']}")


def test_table7_follows_the_floor(eps1):
    """The floor ratios, the ranges of Table 7 at the two ends of eps1 and the spread between
    coordinates, ours and the paper's, as printed, from the CSV's finest points (sat as
    printed) and the paper's values the study used."""
    text = eps1["text"]
    d = lambda r: np.array([_col(r, f"E_d{i}") for i in range(1, 11)])
    fin = _finest(eps1)
    ratio = {c: [d(r).mean() / _col(r, "floor") for r in fin if r["case"] == c] for c in (1, 2, 3, 4)}
    m = _find(
        rf"is ({NUM})-({NUM}) x rho1 sqrt\(eps1 \|d_dot\| / rho3\) for cases 1, 3 and 4 at every eps1 \(case 2: ({NUM})-({NUM})\)", text
    )
    others = [v for c in (1, 3, 4) for v in ratio[c]]
    _check(m[1], min(others), "floor ratio, cases 1, 3, 4, lowest")
    _check(m[2], max(others), "floor ratio, cases 1, 3, 4, highest")
    _check(m[3], min(ratio[2]), "floor ratio, case 2, lowest")
    _check(m[4], max(ratio[2]), "floor ratio, case 2, highest")
    m = _find(rf"from ({NUM})-({NUM})e-3 at ({NUM}) to ({NUM})-({NUM})e-3 at ({NUM})", text)
    for lo, hi, e in ((m[1], m[2], m[3]), (m[4], m[5], m[6])):
        v = np.concatenate([d(r) for r in fin if agrees(e, r["eps1"])])
        assert v.size == 40
        _check(lo, 1e3 * v.min(), f"smallest Table 7 entry at eps1 = {e}")
        _check(hi, 1e3 * v.max(), f"largest Table 7 entry at eps1 = {e}")
    paper7 = {
        c: {m["entry"]: float(m["paper [unit]"]) for m in eps1["match"] if m["case"] == c and m["table"] == "table7"} for c in (1, 2, 3, 4)
    }
    allp = [v for p in paper7.values() for v in p.values()]
    m = _find(rf"The paper's entries are ({NUM})-({NUM})e-3", text)
    _check(m[1], 1e3 * min(allp), "paper's smallest Table 7 entry")
    _check(m[2], 1e3 * max(allp), "paper's largest Table 7 entry")
    m = _find(rf"the entries differ (\d+)-fold between coordinates \(E_d7 = ({NUM})e-3, E_d10 = ({NUM})e-3\)", text)
    for p in paper7.values():  # in every case E_d7 is the smallest, E_d10 the largest
        assert min(p, key=p.get) == "E_d7" and max(p, key=p.get) == "E_d10"
        _check(m[1], p["E_d10"] / p["E_d7"], "paper's spread")
    assert any(agrees(m[2], 1e3 * p["E_d7"]) for p in paper7.values()) and any(agrees(m[3], 1e3 * p["E_d10"]) for p in paper7.values())
    m = _find(rf"Ours differ ({NUM})-({NUM})-fold at every eps1", text)
    spread = [d(r).max() / d(r).min() for r in fin]
    _check(m[1], min(spread), "our smallest spread")
    _check(m[2], max(spread), "our largest spread")


def _match_cell(cell: str, row: dict | None, what: str) -> None:
    if cell == "-":
        assert row is None, what
        return
    assert row is not None, what
    m = re.fullmatch(rf"none \(x({NUM}) at ({NUM})(?:; = at ({NUM}))?(?:; ~({NUM}) extrap\.)?\)", cell)
    if m is None:  # matched: the eps1 values
        printed = cell.split(", ")
        values = [float(v) for v in row["matching_eps1 [m/s or rad/s]"].split(";")]
        assert len(printed) == len(values), (what, cell, values)
        for p, v in zip(printed, values):
            _check(p, v, f"{what}: matching eps1")
        return
    assert row["matching_eps1 [m/s or rad/s]"] == "none", (what, cell)
    _check(m[1], float(row["best_ratio [-]"]), f"{what}: ratio at the closest eps1")
    _check(m[2], float(row["best_eps1 [m/s or rad/s]"]), f"{what}: closest eps1")
    cross = row["crossing_eps1 [m/s or rad/s]"]
    if m[3] is None:
        assert cross == "none", (what, cross)
    else:
        (value,) = [float(v) for v in cross.split(";")]
        _check(m[3], value, f"{what}: crossing eps1")
    extra = float(row["extrapolated_eps1 [m/s or rad/s]"])
    if m[4] is None:
        assert math.isnan(extra), (what, extra)
    else:
        _check(m[4], extra, f"{what}: extrapolated eps1")


def test_match_table_is_match_csv(eps1):
    """Every cell of the README's match table (sat as printed) is its row of ``match.csv``:
    the matching eps1 values, or for an entry matched nowhere the closest eps1 with its
    ratio, the crossing and the extrapolation; "-" where the paper prints no value."""
    text = eps1["text"]
    m = _find(r"\*\*eps1 at which each printed entry is matched within a factor of (\d+)\*\*", text)
    assert float(m[1]) == eps1["cfg"]["study"]["match_factor"]
    table = _table(text, "| entry | case 1 |")
    assert table[0] == ["entry", "case 1", "case 2", "case 3", "case 4"]
    entries = [f"E_{k}" for k in EE] + [f"E_d{i}" for i in range(1, 11)]
    assert [r[0] for r in table[1:]] == entries
    paper = [m for m in eps1["match"] if m["sat_mode"] == "paper"]
    for row in table[1:]:
        for case, cell in zip((1, 2, 3, 4), row[1:]):
            found = [m for m in paper if m["case"] == case and m["entry"] == row[0]]
            _match_cell(cell, found[0] if found else None, f"case {case} {row[0]}")


def test_match_counts_and_claims(eps1):
    """The counts of matched entries, and the sentences after the table, from ``match.csv``
    and the CSV's finest points."""
    text, rows = eps1["text"], [m for m in eps1["match"] if m["sat_mode"] == "paper"]
    eps = sorted(eps1["cfg"]["mode_eps1"]["paper"])
    matched = lambda m: (
        [float(v) for v in m["matching_eps1 [m/s or rad/s]"].split(";")] if m["matching_eps1 [m/s or rad/s]"] != "none" else []
    )
    near = lambda a, b: math.isclose(a, b, rel_tol=1e-5)  # match.csv prints 6 digits
    count = {e: [m for m in rows if any(near(e, v) for v in matched(m))] for e in eps}
    m = _find(
        rf"No eps1 matches them all\. The best single value, eps1 = ({NUM}), matches (\d+) of the (\d+) printed entries "
        rf"\((\d+) of (\d+) in Table 5, (\d+) of (\d+) in Table 7\); the printed ({NUM}) matches one \(case (\d)'s (E_\w+)\)",
        text,
    )
    best = max(count, key=lambda e: len(count[e]))
    _check(m[1], best, "best eps1")
    t5 = [r for r in rows if r["table"] == "table5"]
    assert int(m[2]) == len(count[best]) and int(m[3]) == len(rows) and max(len(v) for v in count.values()) < len(rows)
    assert int(m[4]) == sum(r["table"] == "table5" for r in count[best]) and int(m[5]) == len(t5)
    assert int(m[6]) == sum(r["table"] == "table7" for r in count[best]) and int(m[7]) == len(rows) - len(t5)
    (printed,) = [e for e in eps if agrees(m[8], e)]
    assert [(r["case"], r["entry"]) for r in count[printed]] == [(int(m[9]), m[10])]
    fin = _finest(eps1)
    # "Case 1's position errors are never within 3x."
    m = _find(r"Case 1's position errors are never within (\d+)x\.", text)
    for k in ("x", "y", "z"):
        q = [_col(r, f"E_{k}") / _paper_value(eps1, 1, f"E_{k}") for r in fin if r["case"] == 1]
        assert min(max(v, 1 / v) for v in q) > float(m[1]), k
    # "Case 4's E_y is below the paper's at every eps1 and its E_psi 11x above it at 1e-4."
    m = _find(rf"Case 4's E_y is below the paper's at every eps1 and its E_psi (\d+)x above it at ({NUM})\.", text)
    case4 = [r for r in eps1["rows"] if r["case"] == 4 and r["finest"]]
    assert all(_col(r, "E_y") < _paper_value(eps1, 4, "E_y") for r in case4)
    (r,) = [r for r in fin if r["case"] == 4 and agrees(m[2], r["eps1"])]
    _check(m[1], _col(r, "E_psi") / _paper_value(eps1, 4, "E_psi"), "case 4 E_psi / paper")
    # "Table 7's E_d3 and E_d7 would need eps1 of order 1e-8 to 1e-6 by extrapolation"
    m = _find(rf"Table 7's E_d3 and E_d7 would need eps1 of order ({NUM}) to ({NUM}) by extrapolation", text)
    extra = [float(r["extrapolated_eps1 [m/s or rad/s]"]) for r in rows if r["entry"] in ("E_d3", "E_d7")]
    assert len(extra) == 8 and float(m[1]) <= min(extra) and max(extra) <= float(m[2]), extra
    # "At the smallest width simulated (1e-4, 200x below Table 4's) it is still 2-30x above the paper in 30 of 39 entries."
    m = _find(
        rf"At the smallest width simulated \(({NUM}), (\d+)x below Table 4's\) it is still ({NUM})-({NUM})x above the paper in (\d+) of (\d+) entries",
        text,
    )
    e_min, e_max = min(eps), max(eps)
    _check(m[1], e_min, "smallest eps1")
    _check(m[2], e_max / e_min, "Table 4's eps1 / smallest")
    q = []
    for r in fin:
        if r["eps1"] == e_min:
            q += [_col(r, f"E_d{i}") / p for i in range(1, 11) if (p := _paper_value(eps1, r["case"], f"E_d{i}")) is not None]
    above = [v for v in q if v > float(m[3])]
    assert int(m[6]) == len(q) and int(m[5]) == len(above)
    _check(m[3], min(above), "smallest ratio above")
    _check(m[4], max(above), "largest ratio")


def test_continuous_sat_change(eps1):
    """ "Table 5 moves by at most 0.84 % (E_x at 0.02), Table 7 by at most 5.4e-6 relative":
    the largest relative change between the continuous and the printed sat, case 4, at the
    same eps1 and the same step, over every eps1 of the continuous variant."""
    m = _find(
        rf"\*Continuous sat\* \(case 4, same step\): Table 5 moves by at most ({NUM}) % \((E_\w+) at ({NUM})\), Table 7 by at most ({NUM}) relative",
        eps1["text"],
    )
    paper = {(r["eps1"], r["dt"]): r for r in eps1["rows"] if r["case"] == 4 and r["sat_mode"] == "paper"}
    worst5, worst7 = (0.0, None, None), 0.0
    cont = [r for r in eps1["rows"] if r["sat_mode"] == "continuous"]
    assert len(cont) == len(eps1["cfg"]["mode_eps1"]["continuous"])
    for r in cont:
        p = paper[(r["eps1"], r["dt"])]  # the same step
        for k in EE:
            ch = abs(_col(r, f"E_{k}") / _col(p, f"E_{k}") - 1)
            worst5 = max(worst5, (ch, f"E_{k}", r["eps1"]), key=lambda t: t[0])
        worst7 = max([worst7] + [abs(_col(r, f"E_d{i}") / _col(p, f"E_d{i}") - 1) for i in range(1, 11)])
    _check(m[1], 100 * worst5[0], "largest Table 5 change")
    assert m[2] == worst5[1]
    _check(m[3], worst5[2], "eps1 of the largest Table 5 change")
    _check(m[4], worst7, "largest Table 7 change")


# ------------------------------------------------------------------------------ tuning
def test_tuning_outcome():
    """The default tuning run's held-out outcome, options and timings as printed, from
    ``before_after_case4.json``; the tuned file holds 9 changed gains, one value each."""
    text = _section("# Gain tuning: `uvms-tune`")
    doc = json.loads((TUNING / "before_after_case4.json").read_text())
    c = doc["cases"]["case4"]
    o, t = c["options"], c["timing"]
    m = _find(
        rf"Default run for case (\d) \(({NUM}) s on the 2-core CPU: ({NUM}) s compiling the training gradient, ({NUM}) s for the (\d+) gradient "
        rf"steps, ({NUM}) s compiling and ({NUM}) s running the held-out evaluation",
        text,
    )
    assert int(m[1]) == o["case"] == 4 and int(m[5]) == o["steps"]
    _check(m[2], t["total_s"], "total time")
    _check(m[3], t["compile_s"], "training compile")
    _check(m[4], t["train_loop_s"], "training steps")
    _check(m[6], t["eval_compile_s"], "evaluation compile")
    _check(m[7], t["eval_before_s"] + t["eval_after_s"], "evaluation run")
    m = _find(r"the (\d+) s horizon with the loss window \((\d+), (\d+)\] s and a batch of (\d+) replaced", text)
    assert (float(m[1]), float(m[2]), float(m[3]), int(m[4])) == (
        o["train_duration"],
        o["train_window_start"],
        o["train_duration"],
        o["batch"],
    )
    m = _find(r"evaluated with the paper's non-smooth functions over (\d+) s at a (\d+) ms step", text)
    assert (float(m[1]), float(m[2]) / 1e3) == (o["eval_duration"], o["eval_dt"]) and o["train_mode"] == "smooth"
    m = _find(
        rf"On (\d+) held-out scenarios the RMS end-effector position error fell from ({NUM}) m to ({NUM}) m \(({NUM}) %\), the orientation "
        rf"error from ({NUM}) to ({NUM}) rad \(({NUM}) %\), with the RMS control effort unchanged \(({NUM}) %\) and no failure",
        text,
    )
    assert int(m[1]) == c["n_scenarios"] == c["n_compared"] == o["eval_batch"]
    for (before, after, change), key in (((m[2], m[3], m[4]), "pos"), ((m[5], m[6], m[7]), "ori")):
        _check(before, c[key]["before"], f"{key} before")
        _check(after, c[key]["after"], f"{key} after")
        _check(change, 100 * c[key]["change"], f"{key} change")
        assert c[key]["change"] == pytest.approx(c[key]["after"] / c[key]["before"] - 1, rel=1e-12)
    _check(m[8], 100 * c["effort_abs"]["change"], "RMS control effort change")
    assert c["failures"]["before"] == c["failures"]["after"] == 0 and not any(c["per_scenario"]["diverged_after"])
    # "(9 parameters)": the gains the run changed, each one value shared by the coordinates
    from uvms_jax.control import paper_gains

    m = _find(r"tuned as one shared value each \((\d+) parameters\)", text)
    tuned = tomllib.loads((TUNING / "tuned_gains_case4.toml").read_text())["gains_case4"]
    base = paper_gains(10)
    changed = [
        k for k, v in tuned.items() if not np.array_equal(np.asarray(v, float), np.broadcast_to(np.asarray(getattr(base, k)), np.shape(v)))
    ]
    assert int(m[1]) == len(changed) and not o["per_coordinate"]
    assert all(np.ptp(np.asarray(tuned[k], float)) == 0 for k in changed)


# ------------------------------------------------------------------------------ preset
PRESET_SECTION = "### The BlueROV2 Heavy with a Reach Alpha 5: `uvms-sim --preset bluerov2-alpha5`"


def _preset_tables():
    return {a: json.loads((PRESET / a / "tables.json").read_text()) for a in ("box_lsq", "redistributed", "clip")}


def test_preset_table_is_its_tables_json():
    """Each row of the preset's table is the ``tables.json`` of ``uvms-sim --preset
    bluerov2-alpha5 --allocation ROW`` (case 4, 50 s, Table 4's gains, RMS over (10, 50] s):
    Table 5, the worst thruster's time at a limit, the peak thrust, the RMS wrench errors
    and the energy proxy at the printed precision."""
    from uvms_jax.control import paper_gains

    text = _section(PRESET_SECTION)
    table = _table(text, "| allocation | E_x, E_y, E_z [1e-3 m] |")
    assert table[0][1:] == [
        "E_x, E_y, E_z [1e-3 m]",
        "E_phi, E_theta, E_psi [1e-3 rad]",
        "time at a thrust limit (worst thruster)",
        "peak thrust [N]",
        "RMS wrench error x, y, z [N]",
        "energy proxy [N^1.5 s]",
    ]
    files = _preset_tables()
    assert [r[0] for r in table[1:]] == ["box_lsq (default)", "redistributed", "clip"]
    g = paper_gains(10)
    for row in table[1:]:
        alloc = row[0].split()[0]
        d = files[alloc]
        sim = d["config"]["simulation"]
        assert d["preset"] == "bluerov2-alpha5" and d["config"]["actuators"]["allocation"] == alloc and not d["diverged"]
        assert sim["cases"] == [4] and sim["duration"] == 50.0 and d["window"] == [10.0, 50.0]
        for k, v in d["config"]["gains"].items():  # Table 4's gains
            np.testing.assert_array_equal(np.asarray(v), np.broadcast_to(np.asarray(getattr(g, k)), np.shape(v)), err_msg=k)
        t5, act = d["table5"]["case4"], {k: v["value"] for k, v in d["actuators"]["case4"].items()}
        for cell, keys in ((row[1], EE[:3]), (row[2], EE[3:])):
            for p, k in zip(cell.split(", "), keys, strict=True):
                _check(p, 1e3 * t5[f"E_{k}"], f"{alloc} E_{k}")
        sat = {k.rsplit(".", 1)[1]: v for k, v in act.items() if k.startswith("thrusters.saturation_fraction.")}
        pct, worst = re.fullmatch(rf"({NUM}) % \((T\d)\)", row[3]).groups()
        _check(pct, 100 * max(sat.values()), f"{alloc} time at a thrust limit")
        assert worst == max(sat, key=sat.get)
        _check(row[4], max(v for k, v in act.items() if k.startswith("thrusters.peak_thrust.")), f"{alloc} peak thrust")
        for p, k in zip(row[5].split(", "), "xyz", strict=True):
            _check(p, act[f"thrusters.wrench_error_rms.{k}"], f"{alloc} RMS wrench error {k}")
        _check(row[6], act["thrusters.energy_proxy"], f"{alloc} energy proxy")


def test_preset_sentences():
    """After the table: the thrusters are at a limit for no longer than the first 0.15 s
    (a necessary condition the files hold: the worst thruster's total time at a limit), the
    allocations' Table 5 entries differ by at most 2 %, and no joint motor reaches its limit,
    the largest torque being the shoulder's (q2, the Alpha 5's axis D)."""
    text = _section(PRESET_SECTION)
    files = _preset_tables()
    m = _find(rf"The thrusters reach their limits only in the first ({NUM}) s", text)
    for d in files.values():
        sat = [v["value"] for k, v in d["actuators"]["case4"].items() if k.startswith("thrusters.saturation_fraction.")]
        assert max(sat) * d["config"]["simulation"]["duration"] <= float(m[1])
    m = _find(rf"the allocations' Table 5 entries differ by at most ({NUM}) % on the nominal task", text)
    for k in EE:
        v = [d["table5"]["case4"][f"E_{k}"] for d in files.values()]
        assert max(v) / min(v) - 1 <= float(m[1]) / 100, k
    m = _find(rf"no joint motor reaches its limit \(peak ({NUM}) N m at the shoulder\)", text)
    for d in files.values():
        act = {k: v["value"] for k, v in d["actuators"]["case4"].items()}
        assert all(v == 0.0 for k, v in act.items() if k.startswith("motors.saturation_fraction."))
        peak = {k.rsplit(".", 1)[1]: v for k, v in act.items() if k.startswith("motors.peak_torque.")}
        assert max(peak, key=peak.get) == "q2"
        _check(m[1], peak["q2"], "peak joint torque")


# ------------------------------------------------------------------------------ current study
ROWS = {
    "failure rate, clipped pseudo-inverse": ("current", "clip"),
    "failure rate, box-constrained least squares": ("current", "box_lsq"),
    "tuned gains (below), clipped pseudo-inverse": ("current_tuned", "clip"),
    "tuned gains, box-constrained least squares": ("current_tuned", "box_lsq"),
}


@pytest.fixture(scope="module")
def current():
    out = {}
    for name, folder in CURRENT.items():
        doc = json.loads((folder / "current_study.json").read_text())
        rows = _csv(folder / "current_study.csv")
        assert len(rows) == len(doc["rows"])
        for a, b in zip(rows, doc["rows"]):  # the CSV is the JSON's rows
            assert list(a) == list(b) and all(a[k] == str(v) for k, v in b.items() if not isinstance(v, float))
            assert all(float(a[k]) == v for k, v in b.items() if isinstance(v, float))
        out[name] = doc
    return out


def _row(doc, alloc, speed):
    (r,) = [r for r in doc["rows"] if r["allocation"] == alloc and r["current_speed [m/s]"] == speed]
    return r


def test_current_study_failure_rates(current):
    """The failure-rate table, both studies, is ``current_study.json``: every "k/n" is the
    failed count of its allocation and speed; the study's size, duration, window, threshold
    and gains are those the paragraph names."""
    text = _section(PRESET_SECTION)
    table = _table(text, "| current [m/s] |")
    speeds = [float(s) for s in table[0][1:]]
    assert [r[0] for r in table[1:]] == list(ROWS)
    for row in table[1:]:
        study, alloc = ROWS[row[0]]
        doc = current[study]
        assert doc["study"]["speeds"] == speeds and alloc in doc["study"]["allocations"]
        for s, cell in zip(speeds, row[1:], strict=True):
            r = _row(doc, alloc, s)
            assert cell == f"{r['n_failed']}/{r['n']}", (row[0], s, cell)
            assert r["failure_rate [1]"] == r["n_failed"] / r["n"]
    m = _find(
        rf"runs (\d+) sampled scenarios .*? at each current speed from ({NUM}) to ({NUM}) m/s for each allocation, (\d+) s each; a member "
        rf"fails when it diverges or its RMS position error over \((\d+), (\d+)\] s exceeds ({NUM}) m",
        text,
    )
    for doc in current.values():
        st = doc["study"]
        assert (int(m[1]), float(m[2]), float(m[3]), float(m[4])) == (st["n"], min(st["speeds"]), max(st["speeds"]), st["duration"])
        assert [float(m[5]), float(m[6])] == doc["window"] and float(m[7]) == st["failure_position_rms"]
        assert st["preset"] == "bluerov2-alpha5" and st["case"] == 4
    assert current["current"]["study"]["gains"] is None
    m = _find(r"The last two rows are the gains `uvms-tune --preset` found \(`([^`]+)`", text)
    assert current["current_tuned"]["study"]["gains"] == m[1] and (ROOT / m[1]).is_file()


def test_current_study_sentences(current):
    """The sentences about the table, from the same files: every failure is a divergence,
    the saturation-aware allocation's failures against clipping's, the tuned gains' extra
    failure and median errors, and the survivors' time at a thrust limit below 1 %."""
    text = _section(PRESET_SECTION)
    base, tuned = current["current"], current["current_tuned"]
    assert _find(r"Every failure is a divergence", text)
    for doc in current.values():
        assert all(r["n_failed"] == r["n_diverged"] for r in doc["rows"])
    m = _find(rf"removes the (\w+) failures at ({NUM}) m/s and one of (\w+) at ({NUM}) m/s", text)
    words = dict(zip("one two three four five six seven eight nine ten".split(), range(1, 11)))
    s1, s2 = float(m[2]), float(m[4])
    assert _row(base, "clip", s1)["n_failed"] == words[m[1]] and _row(base, "box_lsq", s1)["n_failed"] == 0
    assert _row(base, "clip", s2)["n_failed"] == words[m[3]] and _row(base, "box_lsq", s2)["n_failed"] == words[m[3]] - 1
    assert _find(r"one scenario more often without current, with the box least squares", text)
    assert _row(tuned, "box_lsq", 0.0)["n_failed"] == _row(base, "box_lsq", 0.0)["n_failed"] + 1
    m = _find(
        rf"median RMS position error ({NUM}) against ({NUM}) m without current, ({NUM}) against ({NUM}) m at ({NUM}) m/s, with clipping",
        text,
    )
    _check(m[1], _row(tuned, "clip", 0.0)["median E_pos [m]"], "tuned median, no current")
    _check(m[2], _row(base, "clip", 0.0)["median E_pos [m]"], "Table 4 median, no current")
    _check(m[3], _row(tuned, "clip", float(m[5]))["median E_pos [m]"], "tuned median, strongest current")
    _check(m[4], _row(base, "clip", float(m[5]))["median E_pos [m]"], "Table 4 median, strongest current")
    # the saturation fraction is the mean over the members that did not diverge: every
    # failure is a divergence (above), so these are the members that survive
    m = _find(rf"The members that survive spend under ({NUM}) % of the time at a thrust limit", text)
    assert max(r["mean thruster saturation fraction [1]"] for r in base["rows"]) < float(m[1]) / 100


# ------------------------------------------------------------------------------ MuJoCo
def test_mujoco_agreement_is_a_measurement():
    """MuJoCo is only in the ``bench`` extra, so the agreement of its model is stated as the
    benchmark run's measurement, with the command that repeats it; the run's file holds it."""
    text = _section("# Speed: `benchmarks/`")
    m = _find(
        rf"its mass matrix and restoring forces agreed with ours to ({NUM}) relative at zeta\(0\) in the run of `benchmarks/results.json`, "
        r"a measurement of `benchmarks.mujoco_model.check_model`, repeated by `python -m benchmarks.run --quick --skip "
        r"closed,latency,defaults,command,gradient,profile`",
        text,
    )
    chk = json.loads((ROOT / "benchmarks" / "results.json").read_text())["plant"]["model_check"]
    assert max(chk["mass_matrix"], chk["restoring"]) <= float(m[1])
    # the command skips every section of the benchmark but the one that runs `check_model`
    src = (ROOT / "benchmarks" / "run.py").read_text()
    sections = ast.literal_eval(re.search(r"^SECTIONS = (\(.*?\))$", src, re.M)[1])
    assert set(sections) - {"closed", "latency", "defaults", "command", "gradient", "profile"} == {"plant"}
    assert "check_model(params, zeta_ref)" in src[src.index("def section_plant") : src.index("def section_closed")]
