"""``Protocol.shared``: one protocol per address and process (the codecs compiled once), and
the address checks of ``Protocol`` still apply to it."""

from __future__ import annotations

import pytest

from drivers.protocol import ENCODER, SYNC, Protocol


def test_one_instance_per_address_with_the_ids_of_a_fresh_protocol() -> None:
    a = Protocol.shared(1, 0x100)
    assert Protocol.shared(1, 0x100) is a
    b = Protocol.shared(2, 0x200)
    assert b is not a
    assert b.ids == Protocol(2, 0x200).ids != a.ids
    assert a.encode(SYNC, {"seq": 7}) == Protocol(1, 0x100).encode(SYNC, {"seq": 7})
    assert b.ids[ENCODER] == 0x200 + (Protocol().ids[ENCODER] - 0x100) + 1


@pytest.mark.parametrize(("node_id", "id_base"), [(True, 0x100), (1, 0x7FF), (0, 0x100)])
def test_a_bad_address_is_refused_even_after_a_good_one_was_shared(node_id, id_base) -> None:
    Protocol.shared(1, 0x100)
    with pytest.raises(ValueError):
        Protocol.shared(node_id, id_base)
