"""CAN id filters in python-can's ``can_id:can_mask`` syntax (``--filter``).

``ID:MASK`` keeps a frame when ``frame_id & MASK == ID & MASK``; ``ID~MASK`` keeps it when they
differ (SocketCAN's ``CAN_INV_FILTER``). Numbers are hex as in ``python -m can.logger
--filter`` and candump. Several filters (comma- or space-separated) keep a frame that matches
any of them. Without ``~`` the filters are also handed to the bus as python-can
``can_filters`` (kernel filtering on SocketCAN).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from can.typechecking import CanFilter as PyCanFilter

from daq.errors import ConfigError

CAN_EFF_MASK = 0x1FFFFFFF


@dataclass(frozen=True)
class CanFilter:
    can_id: int
    can_mask: int
    inverse: bool = False

    def matches(self, arbitration_id: int) -> bool:
        hit = (arbitration_id & self.can_mask) == (self.can_id & self.can_mask)
        return hit != self.inverse

    def text(self) -> str:
        return f"{self.can_id:X}{'~' if self.inverse else ':'}{self.can_mask:X}"


@dataclass(frozen=True)
class CanFilters:
    """Any-of a set of :class:`CanFilter` (empty: keep everything)."""

    filters: tuple[CanFilter, ...] = ()

    def matches(self, arbitration_id: int) -> bool:
        return not self.filters or any(f.matches(arbitration_id) for f in self.filters)

    def __bool__(self) -> bool:
        return bool(self.filters)

    def text(self) -> str:
        return ",".join(f.text() for f in self.filters)

    def python_can(self) -> list[PyCanFilter] | None:
        """As python-can ``can_filters`` for a bus, or None when one is inverse (python-can's
        software filter cannot express it: the caller filters itself)."""
        if any(f.inverse for f in self.filters):
            return None
        return [PyCanFilter(can_id=f.can_id, can_mask=f.can_mask) for f in self.filters]


def parse_filters(items: str | Iterable[str] | None) -> CanFilters:
    """``"110:7FF,200~700"`` (or a list of such strings) -> :class:`CanFilters`;
    :class:`ConfigError` names the bad item."""
    if items is None:
        return CanFilters()
    texts: Sequence[str] = [items] if isinstance(items, str) else list(items)
    out: list[CanFilter] = []
    for text in texts:
        for item in text.replace(",", " ").split():
            inverse = "~" in item
            parts = item.split("~" if inverse else ":")
            if len(parts) != 2:
                raise ConfigError(f"--filter {item!r}: expected can_id:can_mask or "
                                  "can_id~can_mask (hex, e.g. 110:7FF)")
            try:
                can_id, mask = (int(p, 16) for p in parts)
            except ValueError:
                raise ConfigError(f"--filter {item!r}: id and mask must be hex numbers "
                                  "(e.g. 110:7FF)") from None
            if not (0 <= can_id <= CAN_EFF_MASK and 0 <= mask <= CAN_EFF_MASK):
                raise ConfigError(f"--filter {item!r}: id and mask must be in 0..1FFFFFFF")
            out.append(CanFilter(can_id, mask, inverse))
    if not out:
        raise ConfigError(f"--filter {texts!r}: no filter given")
    return CanFilters(tuple(out))
