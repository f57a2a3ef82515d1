"""The results report: runs every paper scenario with and without DAC and regenerates ``docs/results.md``.

``python -m federates.study.report report [--sweep] [--jobs J] [--runs DIR]``; the numbers and figures between
the generated markers of ``docs/results.md`` come from the recorded runs, the rest of the page is hand-written.
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from federates.study.experiments import simulate_inprocess
from federates.study.metrics import AnalysisConfig, analyse
from federates.study.sweep import parse_sweep, run_sweep

__all__ = ["main", "report"]


# ----------------------------------------------------------------------------------------------- report

_INPROCESS = ("transients", "black_start")  # only DAC agents with a constant P*: no bus needed
_PAPER: dict[str, tuple[str, str]] = {
    "transients": ("IV-B", "Without DAC the frequency settles above 60.1 Hz after islanding and near 59.8 Hz after "
                   "the Region 4 pick-up; with DAC it stays within 59.9-60.1 Hz."),
    "black_start": ("IV-C", "Without DAC all 3 GFLs trip (below 56.5 Hz for 160 ms) and the system collapses; "
                    "with DAC no GFL trips."),
    "cyber_attack": ("IV-D", "Without DAC the masked set-points push the frequency out of the band (2-12 s) and "
                     "GFM#1 goes to 0 pu; with DAC the frequency stays within the band."),
}


def _ours(s: dict[str, Any]) -> str:
    if not s.get("ok", True):
        return f"run failed: {s.get('failure')}"
    trips = s.get("gfl_trips") or []
    names = sorted({t["name"] for t in trips})
    return (f"f {s.get('freq_min_hz')}-{s.get('freq_max_hz')} Hz (final {s.get('freq_final_hz')}), "
            f"outside band {s.get('band_violation_s')} s (above {s.get('band_violation_above_s')}, below "
            f"{s.get('band_violation_below_s')}; more than {s.get('band_tol_hz')} Hz outside: "
            f"{s.get('band_violation_tol_s')} s), below 56.5 Hz {s.get('uf2_violation_s')} s, "
            f"GFL trips {len(trips)}{' ' + ','.join(names) if names else ''}, "
            f"collapsed {'yes at ' + str(s.get('collapse_t_s')) + ' s' if s.get('collapsed') else 'no'}")


def report(
    scenarios_dir: Path, docs_dir: Path, runs_dir: Path, *, names: Sequence[str] = tuple(_PAPER),
    sweep: bool = False, stress: bool = False, attack: bool = False, degov1: bool = False, jobs: int = 1,
    reuse: bool = False, inprocess: bool = True,
) -> Path:
    """Run every paper scenario with and without DAC (and the sweep, and the calibrated black start's studies,
    if asked); write ``docs/results.md``."""
    import shutil

    from federates.study.session import run_scenario

    fig_dir = docs_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    import yaml

    rows: list[str] = []
    inproc_rows: list[str] = []
    figures: list[str] = []
    for name in names:
        path = scenarios_dir / f"{name}.yaml"
        res: dict[str, dict[str, Any]] = {}
        for label, no_dac in (("dac", False), ("nodac", True)):
            done = runs_dir / name / label / "summary.json"
            if reuse and done.exists() and json.loads(done.read_text()).get("ok"):
                from federates.study.session import prepare

                res[label] = json.loads(done.read_text())  # re-analysed: metrics may be newer than the run
                res[label].update(analyse(done.parent / "run.mcap", prepare(path, [], no_dac=no_dac)[0]))
                done.write_text(json.dumps(res[label], indent=2))
            else:
                _, res[label] = run_scenario(path, runs_dir / name / label, [], no_dac=no_dac, progress=False)
        from federates.study.plotting import plot_compare

        cfg = AnalysisConfig.from_meta(_meta(path))
        png = fig_dir / f"{name}_compare.png"
        logs = [runs_dir / name / label / "run.mcap" for label in ("dac", "nodac")]
        if all(p.exists() for p in logs):
            plot_compare(logs[0], logs[1], png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz,
                         title=f"{name}: with and without DAC")
            figures.append(f"![{name}](figures/{png.name})")
        sec, claim = _PAPER.get(name, ("", ""))
        rows.append(f"| {sec} `{name}` | {claim} | **without DAC:** {_ours(res['nodac'])}<br>**with DAC:** "
                    f"{_ours(res['dac'])} | {res['dac'].get('wall_s')} / {res['nodac'].get('wall_s')} |")
        (runs_dir / name / "summaries.json").write_text(json.dumps(res, indent=2))
        if inprocess and name in _INPROCESS:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
            ip = {label: simulate_inprocess(doc, policy=label) for label in ("dac", "nodac")}
            (runs_dir / name / "inprocess.json").write_text(json.dumps(ip, indent=2))
            inproc_rows.append(f"| {sec} `{name}` | **without DAC:** {_ours(ip['nodac'])}<br>**with DAC (filtered "
                               f"P):** {_ours(ip['dac'])} |")
    sweep_txt = ""
    if sweep:
        spec_path = scenarios_dir / "inverter_size_sweep.yaml"
        m = _meta(spec_path, key="sweep")
        spec = parse_sweep(f"{m['param']}={m['start']}:{m['stop']}:{m['step']}")
        csv_path = runs_dir / "sweep" / "sweep.csv"
        if not (reuse and csv_path.exists()):
            csv_path = run_sweep(spec_path, [spec], runs_dir / "sweep", jobs=jobs,
                                 policies=("dac", "nodac", "ideal")).csv_path
        from federates.study.plotting import plot_sweep

        shutil.copy(csv_path, fig_dir / "sweep.csv")
        plot_sweep(csv_path, fig_dir / "sweep.png", title="inverter_size_sweep: GFM rating (Fig. 9)")  # (redrawn)
        sweep_txt = _csv_table(fig_dir / "sweep.csv") + "\n![sweep](figures/sweep.png)\n"
    generated = (
        "| case | paper | ours | wall s (DAC / no DAC) |\n|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        + "\n\n".join(figures) + "\n"
    )
    if inproc_rows:
        generated += ("\nIn-process check (`simulate_inprocess`: same grid, DAC agents stepped in the same process "
                      "with the droop's *filtered* P as P_inv; no bus):\n\n| case | ours, in-process |\n|---|---|\n"
                      + "\n".join(inproc_rows) + "\n")
    out = docs_dir / "results.md"
    text = out.read_text(encoding="utf-8") if out.exists() else f"# Results\n\n{_BEGIN}\n{_END}\n"
    if rows:  # (``--only`` with no scenario: only the other parts are regenerated)
        text = _splice(text, _BEGIN, _END, generated)
    if sweep_txt:
        text = _splice(text, _SWEEP_BEGIN, _SWEEP_END, sweep_txt)
    if stress:
        text = _splice(text, _STRESS_BEGIN, _STRESS_END, stress_report(scenarios_dir, fig_dir, runs_dir / "stress",
                                                                       jobs=jobs, reuse=reuse))
    if attack:
        text = _splice(text, _ATTACK_BEGIN, _ATTACK_END, attack_report(scenarios_dir, runs_dir / "attack",
                                                                       reuse=reuse))
    if degov1:
        text = _splice(text, _DEGOV1_BEGIN, _DEGOV1_END, degov1_report(scenarios_dir, fig_dir, runs_dir / "degov1",
                                                                       jobs=jobs, reuse=reuse))
    out.write_text(text, encoding="utf-8")
    return out


# ------------------------------------------------------------------------------ the calibrated black start

_VALVE = "federates.grid.params.diesel.*.params.ropen"
_DAC_FORMS = (  # (label, bounds, capacity_q)
    ("eq. 12/13 as printed", "both", "measured"),
    ("violated-side bounds", "violated", "measured"),
    ("eq. 13 with S alone", "both", "none"),
    ("violated side, S alone", "violated", "none"),
)


def _rows(csv_path: Path) -> list[dict[str, str]]:
    with csv_path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _threshold(rows: list[dict[str, str]], col: str, policy: str) -> tuple[str, str]:
    """The largest value of ``col`` at which the GFLs trip under ``policy``, and the next one (no trip)."""
    pts = sorted((float(r[col]), int(r["gfl_trips"]) > 0, r[col]) for r in rows if r["policy"] == policy)
    trip = [p for p in pts if p[1]]
    if not trip:
        return "none in the range", pts[0][2] if pts else "-"
    nxt = [p for p in pts if p[0] > trip[-1][0]]
    return trip[-1][2], nxt[0][2] if nxt else "-"


def stress_report(scenarios_dir: Path, fig_dir: Path, runs: Path, *, jobs: int = 1, reuse: bool = False) -> str:
    """The studies of ``black_start_stress.yaml`` (all in-process): where its calibrated valve rate decides the
    outcome per policy, what each DAC form does on the variant, the barrier gain alpha, and Fig. 9 on it."""
    import shutil

    from federates.study.sweep import run_sweep

    base, stress = scenarios_dir / "black_start.yaml", scenarios_dir / "black_start_stress.yaml"
    policies = ("dac", "nodac", "ideal")

    def sweep(name: str, path: Path, params: list[str], sets: list[str], pols: Sequence[str]) -> Path:
        csv_path = runs / name / "sweep.csv"
        if reuse and csv_path.exists():
            return csv_path
        return run_sweep(path, [parse_sweep(p) for p in params], runs / name, sets, policies=pols,
                         jobs=jobs).csv_path

    window = _rows(sweep("valve", base, [f"{_VALVE}=0.140:0.150:0.0005"], [], policies))
    window += _rows(sweep("valve-low", base, [f"{_VALVE}=0.130:0.1395:0.0005"], [], ("ideal",)))
    out = ["Where the calibrated value decides the outcome (`black_start.yaml` over the diesels' valve rate "
           f"`{_VALVE}` = 0.140-0.150 pu/s, for the ideal policy from 0.130):\n",
           "| policy | GFLs trip up to (pu/s) | no trip from (pu/s) |", "|---|---:|---:|"]
    for pol in policies:
        last, first = _threshold(window, "ropen", pol)
        out.append(f"| {pol} | {last} | {first} |")
    s_alone = _rows(sweep("valve-s-alone", base, [f"{_VALVE}=0.140:0.150:0.0005"],
                          ["federates.dac-gfm2.params.capacity_q=none"], ("dac",)))
    last, first = _threshold(s_alone, "ropen", "dac")
    out.append(f"| dac, eq. 13 with S alone | {last} | {first} |")
    forms: list[tuple[str, dict[str, dict[str, str]]]] = []
    for label, bounds, cap in _DAC_FORMS:
        sets = [f"federates.dac-gfm2.params.bounds={bounds}", f"federates.dac-gfm2.params.capacity_q={cap}"]
        rows = _rows(sweep(f"alpha-{bounds}-{cap}", stress, ["federates.dac-gfm2.params.alpha=0.1:2.0:0.1"], sets,
                           ("dac",)))
        forms.append((label, {r["alpha"]: r for r in rows}))
    ref = {r["policy"]: r for r in _rows(sweep("policies", stress, ["federates.dac-gfm2.params.alpha=0.1:0.1:1"],
                                               [], ("nodac", "ideal")))}
    import yaml

    stress_doc = yaml.safe_load(stress.read_text(encoding="utf-8"))
    valve = {d["params"]["ropen"] for d in stress_doc["federates"]["grid"]["params"]["diesel"].values()}
    alpha0 = stress_doc["federates"]["dac-gfm2"]["params"]["alpha"]
    out += ["", f"On `black_start_stress.yaml` (valve rate {', '.join(map(str, sorted(valve)))} pu/s; the scenario's "
            f"alpha {alpha0} Hz^-2):\n",
            "| policy | nadir (Hz) | time below 56.5 Hz (s) | GFLs tripped |", "|---|---:|---:|---|"]
    for label, r in [("without DAC", ref["nodac"]), ("ideal policy (bound)", ref["ideal"]),
                     *((f"DAC, {lab}", by["0.1"]) for lab, by in forms)]:
        out.append(f"| {label} | {r['nadir_hz']} | {r['uf2_violation_s']} | {r['gfl_tripped'] or 'none'} |")
    alphas = sorted(forms[0][1], key=float)
    shown = [a for a in alphas if float(a) in (0.1, 0.2, 0.3, 0.5, 1.0, 1.5, 2.0)]
    out += ["", "The barrier gain alpha (Hz^-2) on the variant, nadir in Hz (* = the GFLs trip):\n",
            "| DAC form | " + " | ".join(shown) + " |", "|---|" + "---:|" * len(shown)]
    for label, by in forms:
        cells = [f"{by[a]['nadir_hz']}{'*' if int(by[a]['gfl_trips']) else ''}" for a in shown]
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    mp = _rows(sweep("mp", stress, ["federates.dac-gfm2.params.m_p=0.3:1.2:0.15"],
                     ["federates.dac-gfm2.params.bounds=violated", "federates.dac-gfm2.params.capacity_q=none"],
                     ("dac",)))
    out += ["", "The DAC's droop gain m_p (Hz/pu; the GFM's own is 0.6) with violated-side bounds and S alone, alpha "
            "0.1, nadir in Hz (* = the GFLs trip):\n",
            "| m_p | " + " | ".join(r["m_p"] for r in mp) + " |", "|---|" + "---:|" * len(mp),
            "| nadir | " + " | ".join(f"{r['nadir_hz']}{'*' if int(r['gfl_trips']) else ''}" for r in mp) + " |"]
    fig9 = sweep("fig9", stress, ["federates.grid.params.gfm.gfm2.rating_kva=55:85:2.5"], [], policies)
    from federates.study.plotting import plot_sweep

    shutil.copy(fig9, fig_dir / "sweep_stress.csv")
    plot_sweep(fig9, fig_dir / "sweep_stress.png", params=["rating_kva"],
               title="Fig. 9 on the calibrated black start (black_start_stress.yaml)")
    f9 = _rows(fig9) + [{**r, "policy": "dac, S alone"} for r in _rows(sweep(
        "fig9-s-alone", stress, ["federates.grid.params.gfm.gfm2.rating_kva=55:85:2.5"],
        ["federates.dac-gfm2.params.capacity_q=none"], ("dac",)))]
    out += ["", "Fig. 9 on the variant (GFM rating 55-85 kVA; time below 56.5 Hz in s, * = the GFLs trip):\n",
            "| policy | " + " | ".join(sorted({r["rating_kva"] for r in f9}, key=float)) + " |",
            "|---|" + "---:|" * len({r["rating_kva"] for r in f9})]
    for pol in (*policies, "dac, S alone"):
        rs = sorted((r for r in f9 if r["policy"] == pol), key=lambda r: float(r["rating_kva"]))
        out.append(f"| {pol} | " + " | ".join(f"{r['uf2_violation_s']}{'*' if int(r['gfl_trips']) else ''}"
                                              for r in rs) + " |")
    out += ["", "![Fig. 9 on the calibrated black start](figures/sweep_stress.png)"]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------- the black start at DEGOV1 defaults

_DEGOV1_K = "federates.grid.params.diesel.*.params.degov1.k"


def _trip_text(trips: Sequence[dict[str, Any]]) -> str:
    """GFL trips grouped by time and protection function, e.g. ``gfl1, gfl2 at 2.37 s (OF2)``."""
    groups: dict[tuple[float, str], list[str]] = {}
    for t in trips:
        groups.setdefault((t["t_s"], str(t["reason"]).split(":")[0]), []).append(t["name"])
    return "; ".join(f"{', '.join(sorted(n))} at {ts} s ({fn})" for (ts, fn), n in sorted(groups.items())) or "none"


def degov1_report(scenarios_dir: Path, fig_dir: Path, runs: Path, *, jobs: int = 1, reuse: bool = False) -> str:
    """The studies of ``black_start_degov1.yaml`` (the black start with GridLAB-D's DEGOV1 defaults, nothing
    calibrated): the runs with and without DAC over the bus and their figure, the three policies in-process
    with the trips and the collapse named, and the outcome against the GFM's rating (Fig. 9's axis) and against
    the governor's actuator gain K."""
    import yaml

    from federates.study.plotting import plot_compare
    from federates.study.session import run_scenario
    from federates.study.sweep import run_sweep

    path = scenarios_dir / "black_start_degov1.yaml"
    cfg = AnalysisConfig.from_meta(_meta(path))
    logs = {}
    for label, no_dac in (("dac", False), ("nodac", True)):
        done = runs / "bus" / label / "summary.json"
        if not (reuse and done.exists()):
            run_scenario(path, done.parent, [], no_dac=no_dac, progress=False)
        logs[label] = done.parent / "run.mcap"
    png = fig_dir / "black_start_degov1_compare.png"
    plot_compare(logs["dac"], logs["nodac"], png, band_hz=cfg.band_hz, uf2_hz=cfg.uf2_hz,
                 title="black_start_degov1: with and without DAC")
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    pols = ("nodac", "dac", "ideal")
    ip_path = runs / "inprocess.json"
    if reuse and ip_path.exists():
        ip = json.loads(ip_path.read_text())
    else:
        ip = {pol: simulate_inprocess(doc, policy=pol) for pol in pols}
        ip_path.parent.mkdir(parents=True, exist_ok=True)
        ip_path.write_text(json.dumps(ip, indent=2))
    names = {"nodac": "without DAC", "dac": "with DAC (eq. 12/13 as printed)", "ideal": "ideal policy (bound)"}
    out = ["In-process, the three policies (`simulate_inprocess`; the run over the bus is the figure below):\n",
           "| policy | frequency min-max (Hz) | time below 56.5 Hz (s) | GFL trips | collapse |",
           "|---|---|---:|---|---|"]
    for pol in pols:
        r = ip[pol]
        col = f"{r['collapse_cause']} at {r['collapse_t_s']} s: {r['collapse_reason']}" if r.get("collapsed") else "no"
        out.append(f"| {names[pol]} | {r['freq_min_hz']}-{r['freq_max_hz']} | {r['uf2_violation_s']} | "
                   f"{_trip_text(r.get('gfl_trips') or [])} | {col} |")

    def sweep(name: str, param: str, policies: Sequence[str]) -> list[dict[str, str]]:
        csv_path = runs / name / "sweep.csv"
        if not (reuse and csv_path.exists()):
            csv_path = run_sweep(path, [parse_sweep(param)], runs / name, [], policies=policies, jobs=jobs).csv_path
        return _rows(csv_path)

    def cell(r: dict[str, str]) -> str:
        end = f"{r['collapse_cause'].replace('_', ' ')} {r['collapse_t_s']} s" if r["collapsed"] == "true" else "holds"
        return f"{r['nadir_hz']}, {r['gfl_trips']} trips, {end}"

    for title, param, col, policies in (
        ("The GFM's rating (Fig. 9's axis), kVA", "federates.grid.params.gfm.gfm2.rating_kva=55:145:15",
         "rating_kva", pols),
        ("The diesels' DEGOV1 actuator gain K (GridLAB-D's default 0.8)", f"{_DEGOV1_K}=0.8:8.8:1.0", "k",
         ("nodac", "ideal")),
    ):
        rows = sweep(col, param, policies)
        vals = sorted({r[col] for r in rows}, key=float)
        out += ["", f"{title}: nadir (Hz), GFL trips, and whether the island holds:\n",
                f"| policy | {' | '.join(vals)} |", "|---|" + "---:|" * len(vals)]
        for pol in policies:
            by = {r[col]: r for r in rows if r["policy"] == pol}
            out.append(f"| {names[pol]} | " + " | ".join(cell(by[v]) for v in vals) + " |")
    out += ["", "![black_start_degov1](figures/black_start_degov1_compare.png)"]
    return "\n".join(out) + "\n"


_BEGIN, _END = "<!-- results:begin (generated) -->", "<!-- results:end -->"
_SWEEP_BEGIN, _SWEEP_END = "<!-- sweep:begin (generated) -->", "<!-- sweep:end -->"
_STRESS_BEGIN, _STRESS_END = "<!-- stress:begin (generated) -->", "<!-- stress:end -->"
_ATTACK_BEGIN, _ATTACK_END = "<!-- attack:begin (generated) -->", "<!-- attack:end -->"
_DEGOV1_BEGIN, _DEGOV1_END = "<!-- degov1:begin (generated) -->", "<!-- degov1:end -->"


def _splice(text: str, begin: str, end: str, body: str) -> str:
    """Replace what lies between the two markers (appending them if absent); the rest is hand-written."""
    if begin not in text or end not in text:
        text = text.rstrip("\n") + f"\n\n{begin}\n{end}\n"
    head, _, rest = text.partition(begin)
    _, _, tail = rest.partition(end)
    return f"{head}{begin}\n{body.strip()}\n{end}{tail}"


def _meta(path: Path, key: str = "analysis") -> dict[str, Any]:
    import yaml

    return dict((yaml.safe_load(path.read_text(encoding="utf-8")).get("meta") or {}).get(key) or {})


def _csv_table(path: Path) -> str:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    keep = [i for i, c in enumerate(rows[0]) if c in
            ("rating_kva", "policy", "nadir_hz", "uf2_violation_s", "uf2_longest_s", "gfl_trips", "collapsed",
             "outcome")]
    lines = ["| " + " | ".join(rows[0][i] for i in keep) + " |", "|" + "---|" * len(keep)]
    lines += ["| " + " | ".join(r[i] for i in keep) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"


def attack_report(scenarios_dir: Path, runs: Path, *, reuse: bool = False) -> str:
    """IV-D over the bus: which choices decide whether the DAC keeps the frequency in the band while the set-points
    of GFM#2 and GFM#3 are masked — the barrier gain alpha, the secondary's frequency gain c_f, and what the
    attack holds (``mask``: the value before the attack; ``freeze``: the first value in the window)."""
    from federates.study.sweep import run_sweep

    path = scenarios_dir / "cyber_attack.yaml"

    def sweep(name: str, param: str, sets: list[str], pols: Sequence[str]) -> list[dict[str, str]]:
        csv_path = runs / name / "sweep.csv"
        if not (reuse and csv_path.exists()):
            csv_path = run_sweep(path, [parse_sweep(param)], runs / name, sets, policies=pols, mode="bus").csv_path
        return _rows(csv_path)

    def cell(r: dict[str, str]) -> str:
        return f"{r['band_violation_tol_s']} ({r['nadir_hz']}-{r['freq_max_hz']})"

    out = ["Time more than 10 mHz outside 59.9-60.1 Hz in s (frequency range in Hz), `cyber_attack.yaml` over "
           "the bus:\n"]
    alpha = sweep("alpha", "federates.dac-*.params.alpha=5:45:10", [], ("dac",))
    base = {r["policy"]: r for r in sweep("cf", "federates.secondary.params.c_f=4:4:1", [], ("dac", "nodac"))}
    out += ["| alpha (Hz^-2) | without DAC | " + " | ".join(r["alpha"] for r in alpha) + " |",
            "|---|---:|" + "---:|" * len(alpha),
            f"| with DAC | {cell(base['nodac'])} | " + " | ".join(cell(r) for r in alpha) + " |"]
    cf = sweep("cf-range", "federates.secondary.params.c_f=1:7:2", [], ("dac", "nodac"))
    vals = sorted({r["c_f"] for r in cf}, key=float)
    out += ["", "The secondary's frequency gain c_f (pu/(Hz·s); the scenario's 4):\n",
            "| policy | " + " | ".join(vals) + " |", "|---|" + "---:|" * len(vals)]
    for pol in ("nodac", "dac"):
        by = {r["c_f"]: r for r in cf if r["policy"] == pol}
        out.append(f"| {pol} | " + " | ".join(cell(by[v]) for v in vals) + " |")
    frz = {r["policy"]: r for r in sweep("freeze", "federates.secondary.params.c_f=4:4:1",
                                        ["federates.attacker.params.mode=freeze"], ("dac", "nodac"))}
    out += ["", "What the attack holds (c_f 4, alpha 10):\n", "| attack | without DAC | with DAC |", "|---|---:|---:|",
            f"| mask (the value before the attack) | {cell(base['nodac'])} | {cell(base['dac'])} |",
            f"| freeze (the first value in the window) | {cell(frz['nodac'])} | {cell(frz['dac'])} |"]
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m federates.study.report report [--sweep] [--jobs J] [--runs DIR]``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m federates.study.report")
    sub = ap.add_subparsers(dest="cmd", required=True)
    rp = sub.add_parser("report", help="run the paper scenarios and regenerate docs/results.md")
    rp.add_argument("--sweep", action="store_true", help="also run the Fig. 9 inverter-size sweep")
    rp.add_argument("--stress", action="store_true",
                    help="also the calibrated black start's studies (valve-rate window, DAC forms, alpha, Fig. 9)")
    rp.add_argument("--attack", action="store_true",
                    help="also the IV-D choices (alpha, the secondary's gains, the attack mode; over the bus)")
    rp.add_argument("--degov1", action="store_true",
                    help="also the black start at GridLAB-D's DEGOV1 defaults (policies, GFM rating, governor gain)")
    rp.add_argument("--jobs", type=int, default=1, help="parallel runs in the sweep")
    rp.add_argument("--runs", type=Path, default=Path("runs/report"), help="where the runs go")
    rp.add_argument("--reuse", action="store_true", help="keep runs whose summary.json exists (redraw only)")
    rp.add_argument("--no-inprocess", action="store_true", help="skip the in-process filtered-P check")
    rp.add_argument("--only", nargs="*", default=list(_PAPER), help="scenario names to run")
    root = Path(__file__).resolve().parents[2]
    rp.add_argument("--root", type=Path, default=root, help="project root (scenarios/, docs/)")
    a = ap.parse_args(argv)
    out = report(a.root / "scenarios", a.root / "docs", a.runs, names=a.only, sweep=a.sweep, stress=a.stress,
                 attack=a.attack, degov1=a.degov1,
                 jobs=a.jobs,
                 reuse=a.reuse, inprocess=not a.no_inprocess)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
