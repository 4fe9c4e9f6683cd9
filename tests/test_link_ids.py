"""The server's id record (engine/link/ids.py) is a set of strings: the same answers as ``set``
for any ids the protocol allows, and numbered sessions cost no memory per move."""

from __future__ import annotations

import string
import sys

from hypothesis import given, settings
from hypothesis import strategies as st

from actsense.engine.link.ids import IdSet

ID_CHARS = string.ascii_letters + string.digits + "_.:-"
ids = st.one_of(
    st.text(ID_CHARS, min_size=1, max_size=64),
    st.builds(
        lambda p, n, s: f"{p}{n}{s}",
        st.sampled_from(["m", "h", "", "x:"]),
        st.integers(0, 10**20),
        st.sampled_from(["", ".r1", ".r2", ".ab12", "0"]),
    ),
    st.builds(lambda n: f"m{n:04d}", st.integers(0, 20)),  # leading zeros: not the same text as m7
)


@settings(max_examples=300, deadline=None)
@given(st.lists(ids, max_size=60), st.lists(ids, max_size=30))
def test_same_answers_as_a_set(added, asked):
    record, plain = IdSet(), set()
    for mid in added:
        record.add(mid)
        plain.add(mid)
        assert mid in record
    for mid in added + asked:
        assert (mid in record) == (mid in plain), mid
    assert len(record) == len(plain)


def test_out_of_order_numbers_fold_into_the_run():
    record = IdSet()
    for n in (3, 5, 1, 4, 2):
        record.add(f"m{n}")
    assert all(f"m{n}" in record for n in range(1, 6)) and "m6" not in record and "m0" not in record
    assert "m05" not in record and "m5.r1" not in record and len(record) == 5
    numbers = record._numbered[("m", "")]
    assert numbers.high == 5 and not numbers.beyond


def test_a_long_numbered_session_stays_small():
    record = IdSet()
    for n in range(1, 100_001):
        record.add(f"m{n}")
        if n % 1000 == 0:
            record.add(f"m{n}.r1")  # a retry now and then
    numbers = record._numbered[("m", "")]
    assert numbers.high == 100_000 and not numbers.beyond and len(record) == 100_100
    retries = record._numbered[("m", ".r1")]
    assert sys.getsizeof(retries.beyond) < 16_000  # the 100 retries, not 100,000 moves
