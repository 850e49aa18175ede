"""What the operator says about a test when the rig does not report it: :class:`TestFacts`.

A rig without a status message records no masses, arm, test id or test type. They come from the
command line (``rigtwin replay --mass-kg --arm-m --experiment``) or from a test sheet, a CSV with
a header row and one row per recording::

    file,test_id,mass_left_kg,mass_right_kg,arm_length_m,experiment
    drop-07.mcap,7,20,20,0.6,mass-release-2

``file`` is matched against the recording's name (or its path relative to the sheet); a
single ``mass_kg`` column stands for both sides; empty cells mean "not given". Every given
figure wins over what the recording says, and :attr:`TestFacts.source` says where it came from
(shown in the replay report).
"""

from __future__ import annotations

import contextlib
import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

from twin.errors import ParameterError

SHEET_COLUMNS = ("file", "test_id", "mass_left_kg", "mass_right_kg", "mass_kg", "arm_length_m",
                 "experiment")


@dataclass(frozen=True)
class TestFacts:
    """Test figures given by the operator; None = not given (the recording's value is used)."""

    __test__ = False  # not a pytest class

    source: str = "command line"
    test_id: str | None = None
    mass_left_kg: float | None = None
    mass_right_kg: float | None = None
    arm_length_m: float | None = None
    experiment: str | None = None
    #: per-figure source where it differs from ``source`` (after :meth:`merged`)
    origins: dict[str, str] = field(default_factory=dict)

    def source_of(self, name: str) -> str:
        """Where figure ``name`` (a field name) came from."""
        return self.origins.get(name, self.source)

    @property
    def empty(self) -> bool:
        return all(v is None for v in (self.test_id, self.mass_left_kg, self.mass_right_kg,
                                       self.arm_length_m, self.experiment))

    def merged(self, other: TestFacts) -> TestFacts:
        """These facts, with the gaps filled from ``other`` (the command line over a sheet)."""
        names = ("test_id", "mass_left_kg", "mass_right_kg", "arm_length_m", "experiment")
        pick = {k: getattr(self, k) if getattr(self, k) is not None else getattr(other, k)
                for k in names}
        origins = {k: self.source_of(k) if getattr(self, k) is not None else other.source_of(k)
                   for k in names}
        src = self.source if other.empty else (other.source if self.empty
                                               else f"{self.source} and {other.source}")
        return TestFacts(source=src, origins=origins, **pick)


def _cell_float(text: str, where: str, lo: float, hi: float) -> float | None:
    text = text.strip()
    if not text:
        return None
    try:
        v = float(text)
    except ValueError:
        raise ParameterError(f"{where}: expected a number, got {text!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ParameterError(f"{where}: must be in [{lo:g}, {hi:g}], got {text!r}")
    return v


def load_sheet(path: str | Path, recording: str | Path) -> TestFacts:
    """The row of ``recording`` in the test sheet ``path`` (see module doc).

    Raises
    ------
    ParameterError : the sheet cannot be read, lacks the ``file`` column, has a bad cell, or
        has no row (or several) for the recording.
    """
    p, rec = Path(path), Path(recording)
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
            header = [h.strip() for h in (rows[0].keys() if rows else [])]
    except FileNotFoundError:
        raise ParameterError(f"{p}: no such test sheet") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ParameterError(f"{p}: cannot read the test sheet: {exc}") from exc
    if "file" not in header:
        raise ParameterError(f"{p}: test sheet needs a header row with a 'file' column "
                             f"(columns: {', '.join(SHEET_COLUMNS)})")
    unknown = [h for h in header if h and h not in SHEET_COLUMNS]
    if unknown:
        raise ParameterError(f"{p}: unknown column(s) {', '.join(unknown)} (known: "
                             f"{', '.join(SHEET_COLUMNS)})")
    names = {rec.name, str(rec)}
    with contextlib.suppress(ValueError):  # the recording is not below the sheet's folder
        names.add(str(rec.resolve().relative_to(p.resolve().parent)))
    hits = [(i, r) for i, r in enumerate(rows, start=2)
            if (r.get("file") or "").strip() in names]
    if not hits:
        raise ParameterError(f"{p}: no row for {rec.name} (column 'file')")
    if len(hits) > 1:
        raise ParameterError(f"{p}: rows {', '.join(str(i) for i, _ in hits)} all name "
                             f"{rec.name}")
    line, row = hits[0]
    cells = {k.strip(): (v or "") for k, v in row.items() if k}
    where = f"{p} line {line}"
    both = _cell_float(cells.get("mass_kg", ""), f"{where}: mass_kg", 0.0, 1000.0)
    left = _cell_float(cells.get("mass_left_kg", ""), f"{where}: mass_left_kg", 0.0, 1000.0)
    right = _cell_float(cells.get("mass_right_kg", ""), f"{where}: mass_right_kg", 0.0, 1000.0)
    arm = _cell_float(cells.get("arm_length_m", ""), f"{where}: arm_length_m", 0.0, 10.0)
    if arm == 0.0:
        raise ParameterError(f"{where}: arm_length_m: must be positive")
    return TestFacts(
        source=f"test sheet {p.name} line {line}",
        test_id=cells.get("test_id", "").strip() or None,
        mass_left_kg=left if left is not None else both,
        mass_right_kg=right if right is not None else both,
        arm_length_m=arm,
        experiment=cells.get("experiment", "").strip() or None,
    )
