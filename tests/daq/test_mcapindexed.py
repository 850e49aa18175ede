"""Messages found through a chunk's message indexes are exactly those a walk of its records
finds (events, raw frames, both), and a chunk whose index does not fit is left to the walk."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from daq.mcapchunks import walk
from daq.mcapindexed import indexed_records
from daq.mcapio import McapSource
from daq.schema import EVENTS_TOPIC, RAW_TOPIC

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "mass-release-2.mcap"


@pytest.mark.parametrize("topics", [[EVENTS_TOPIC], [RAW_TOPIC], [EVENTS_TOPIC, RAW_TOPIC]])
def test_indexed_messages_are_the_walked_ones(topics: list[str]) -> None:
    with McapSource(RECORDING) as src:
        ids = {cid for cid, ch in src.summary.channels.items() if ch.topic in topics}
        assert ids
        found = 0
        for ci in src.summary.chunk_indexes:
            data = src.chunk_bytes(ci)
            got = indexed_records(src.read_at, ci, data, ids)
            assert got is not None  # the recorder writes message indexes
            assert got == walk(data, ids)
            found += len(got)
        assert found > 0


def test_a_chunk_without_a_fitting_index_is_left_to_the_walk() -> None:
    with McapSource(RECORDING) as src:
        ci = max(src.summary.chunk_indexes, key=lambda c: len(c.message_index_offsets))
        data = src.chunk_bytes(ci)
        ids = set(ci.message_index_offsets)
        bare = dataclasses.replace(ci, message_index_offsets={})
        assert indexed_records(src.read_at, bare, data, ids) is None  # no index at all
        cid = next(iter(ids))
        # the index of one channel pointed at another channel's record: not trusted
        wrong = dict(ci.message_index_offsets)
        other = next(c for c in ids if c != cid)
        wrong[cid] = ci.message_index_offsets[other]
        moved = dataclasses.replace(ci, message_index_offsets=wrong)
        assert indexed_records(src.read_at, moved, data, {cid}) is None
