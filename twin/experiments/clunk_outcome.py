"""The outcome of the at-clunk variants as figures (paper 5.7), and the README's text of them.

:func:`outcome` reduces the runs of :data:`twin.experiments.clunk.VARIANTS` to the figures the
paper reports; :func:`markdown` writes them as the README block that ``tools/readme_figures.py``
keeps current (a test compares the README with the runs, so the README cannot drift from the code).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from twin.experiments.clunk import ClunkResult

RELEASE_S = 4.5  # the brake release of the driving event
MAIN_END_S = 4.67  # the paper's "minor impacts after 4.67 s"
LATE_S = (4.65, 4.75)  # the later shuffle cycles of paper 5.7
MESHES = ("trans_mesh", "fd_mesh")
#: the markers of the README block (tools/readme_figures.py rewrites what lies between)
README_BEGIN = "<!-- at-clunk-figures:begin (tools/readme_figures.py) -->"
README_END = "<!-- at-clunk-figures:end -->"


@dataclass(frozen=True)
class VariantOutcome:
    """Impact figures of one variant (times in s, counts over both meshes)."""

    variant: str
    first_separation_s: float | None  # after the brake release, earliest of the meshes
    first_impact_s: float | None
    main_impacts: int  # release .. 4.67 s
    late_impacts: int  # 4.65 .. 4.75 s
    impacts_before_6_s: int  # whole run up to 6 s (the engine transient alone ends long before)
    sides: tuple[int, ...]  # contact sides of every impact (1: drive flank)


def _one(name: str, r: ClunkResult) -> VariantOutcome:
    seps = [t for m in MESHES for t in r.separations_in(m, RELEASE_S, 8.0)]
    imps = [t for m in MESHES for t in r.impacts_in(m, RELEASE_S, 8.0)]
    return VariantOutcome(
        variant=name,
        first_separation_s=min(seps, default=None),
        first_impact_s=min(imps, default=None),
        main_impacts=sum(len(r.impacts_in(m, RELEASE_S, MAIN_END_S)) for m in MESHES),
        late_impacts=sum(len(r.impacts_in(m, *LATE_S)) for m in MESHES),
        impacts_before_6_s=sum(len(r.impacts_in(m, 0.0, 6.0)) for m in MESHES),
        sides=tuple(sorted({i.side for i in r.sim.impacts})),
    )


def outcome(results: Mapping[str, ClunkResult]) -> dict[str, VariantOutcome]:
    """Figures per variant name, in the order given."""
    return {name: _one(name, r) for name, r in results.items()}


def _ms(t: float | None, ref: float | None) -> str:
    if t is None or ref is None:
        return "none"
    ms = round((t - ref) * 1e3, 2) + 0.0  # + 0.0: no "-0.00"
    return f"{ms:+.2f} ms"


def markdown(figures: Mapping[str, VariantOutcome]) -> str:
    """The README block: one table row per variant (first separation after the release, shift of
    the first impact against the baseline, impacts in the main and late windows)."""
    base = figures.get("baseline")
    rows = [
        "| variant | first separation after release | first impact vs baseline "
        f"| impacts {RELEASE_S:g}-{MAIN_END_S:g} s | impacts {LATE_S[0]:g}-{LATE_S[1]:g} s "
        "| impacts 0-6 s |",
        "|---|---|---|---|---|---|",
    ]
    for f in figures.values():
        ref = base.first_impact_s if base is not None else None
        rows.append(
            f"| {f.variant} | {_ms(f.first_separation_s, RELEASE_S)} "
            f"| {_ms(f.first_impact_s, ref) if f.variant != 'baseline' else '-'} "
            f"| {f.main_impacts} | {f.late_impacts} | {f.impacts_before_6_s} |")
    return "\n".join(rows) + "\n"


def parse_markdown(block: str) -> dict[str, tuple[str, ...]]:
    """The cells of :func:`markdown`'s rows by variant (for checking a README against runs)."""
    rows = [r.strip().strip("|").split("|") for r in block.strip().splitlines()[2:]]
    return {c[0].strip(): tuple(x.strip() for x in c[1:]) for c in rows}
