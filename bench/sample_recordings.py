"""The shipped sample recordings replayed against the twin: the README's figures, printed.

The three recordings are tests of one emulated rig (``recordings/README.md``). Each is replayed
(``rigtwin replay``'s path: load-step gains, or the rest for the rocking test) with the shipped
parameters, then with the parameters ``rigtwin identify`` learns from experiment I alone, from
two starts (``rigtwin model params``: the flywheel set split; and split with splines and a
stiffening tyre at typical values), friction, damping, axle and tyre stiffness and hub inertia
free, the output shaft's stiffness held (experiment I fixes only its gain over it): NRMSE per
channel over 1.0 and 1.4 s, load-step gains against the truth's, lash passages and the first
separation measured and simulated. The rocking test is also replayed cut at its hands-off (the
paper's way: the state fitted to the free response). One core, about a minute.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from twin.analysis.measured import load_measured
from twin.analysis.replay import run_against_twin
from twin.analysis.testrun import TWIST_CHANNELS, TestRun
from twin.identify.fit import identify
from twin.identify.params import write_params
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml
from twin.model.structure import with_structure

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"
FILES = ("mass-release-1", "mass-release-2", "rocking")
FREE = ["friction", "damping", "stiffness.axle_left_nm_per_rad",
        "stiffness.axle_right_nm_per_rad", "stiffness.tyre_nm_per_rad", "inertia.hub_kgm2"]


def nrmse(run: TestRun, window: str) -> str:
    assert run.comparison is not None
    return " / ".join(f"{run.comparison.channels[ch].nrmse.get(window, float('nan')):.3f}"
                      for ch in TWIST_CHANNELS)


def passages(run: TestRun) -> str:
    lash = run.comparison.lash if run.comparison is not None else None
    if lash is None or lash.measured is None or lash.simulated is None:
        return "-"
    out = []
    for el in ("parking_pawl", "final_drive"):
        out.append(f"{el} {lash.measured.count.get(el, 0)} / {lash.simulated.count.get(el, 0)}")
    first = (lash.measured.first_separation_t_s, lash.simulated.first_separation_t_s)
    sep = " / ".join("none" if t is None else f"{t:.3f} s" for t in first)
    return ", ".join(out) + f"; first separation {sep}"


def gains(run: TestRun, truth: dict[str, Any]) -> str:
    chans = run.calibration.get("channels", {})
    true = {g["channel"]: g["gain_mv_per_rad"] for g in truth["gauges"]}
    return ", ".join(f"{ch} {chans[ch]['gain_mv_per_rad']:.0f} ({chans[ch].get('source', '?')}; "
                     f"truth {true[ch]:.0f})" for ch in TWIST_CHANNELS if ch in chans)


def main() -> None:
    truths = {n: json.loads((RECORDINGS / f"{n}.truth.json").read_text()) for n in FILES}
    seeds = {t["seed"] for t in truths.values()}
    print(f"shipped recordings of emulator rig seed {', '.join(map(str, sorted(seeds)))}")
    with tempfile.TemporaryDirectory() as tmp:
        files: list[tuple[str, Path | None]] = [("shipped parameters", None)]
        for pieces in (["split-rollers"], ["split-rollers", "splines", "stiffening-tyre"]):
            tag = "+".join(pieces)
            start = write_params(Path(tmp) / f"{tag}.toml",
                                 with_structure(read_toml(DEFAULT_RIG_PARAMS), pieces))
            res = identify([load_measured(RECORDINGS / "mass-release-1.mcap")], start, FREE)
            ident = write_params(Path(tmp) / f"identified-{tag}.toml", res.document)
            print(f"identified from mass-release-1.mcap with {tag}: {res.n_solves} solves, "
                  f"{res.wall_s:.1f} s")
            files.append((f"identified from I ({tag})", ident))
        for label, params in files:
            print(f"\n{label} (NRMSE axle L / axle R / output shaft):")
            for name in FILES:
                run = run_against_twin(load_measured(RECORDINGS / f"{name}.mcap"),
                                       params_path=params)
                print(f"  {name}: 1.0 s {nrmse(run, '1.0')}; 1.4 s {nrmse(run, '1.4')}")
                print(f"    gains: {gains(run, truths[name])}")
                print(f"    lash passages measured / simulated: {passages(run)}")
            cut = run_against_twin(load_measured(RECORDINGS / "rocking.mcap", pre_s=0.02),
                                   params_path=params)
            print(f"  rocking cut at the hands-off (state fitted to the free response): 1.0 s "
                  f"{nrmse(cut, '1.0')}")


if __name__ == "__main__":
    main()
