"""The command center's anchors: while an anchor is alive its first announcement stands, also
when that announcement reached the command center before the anchor's liveliness token."""

import numpy as np

from anchors.node import announcement
from command_center.node import State
from command_center.store import Store
from common.edge.codec import encode
from common.edge.pulse_library import load_pulse_set
from common.edge.scenario import default_scenario

SC = default_scenario()
PS = load_pulse_set(4)


def _ann(a, offset=(0.0, 0.0, 0.0)):
    m = announcement(SC, SC.site_id, a.id, PS, a.pulse, SC.anchor_enu(a) + np.asarray(offset, float))
    return m, encode(m)


def test_an_announcement_heard_before_the_token_stands_once_the_token_comes(tmp_path):
    st = State(SC, Store(tmp_path / "cc.sqlite", "run-1"))
    a = SC.anchors[1]
    true, forged = _ann(a), _ann(a, (3.0, 0.0, 0.0))
    assert st.add_anchor(*true, alive=False) is None           # its first announcement, before the token
    st.anchor_alive(a.id)                                      # the token comes
    why = st.add_anchor(*forged, alive=True)                   # a forgery before its next announcement
    assert why is not None and "moves live anchor" in why and "3.00 m" in why
    assert np.allclose(st.anchors[a.id].enu_m, SC.anchor_enu(a), atol=1e-6)
    # once it has left, the next announcement of it (a new node, a new survey) is taken
    st.anchor_left(a.id)
    st.anchor_alive(a.id)
    assert st.add_anchor(*forged, alive=True) is None
    assert np.allclose(st.anchors[a.id].enu_m, SC.anchor_enu(a) + [3.0, 0.0, 0.0], atol=1e-6)


def test_an_anchor_restored_from_the_store_is_not_pinned_by_its_token(tmp_path):
    db = tmp_path / "cc.sqlite"
    st = State(SC, Store(db, "run-1"))
    a = SC.anchors[2]
    assert st.add_anchor(*_ann(a), alive=True) is None
    st.store.close()
    again = State(SC, Store(db))                               # a restarted command center
    assert a.id in again.anchors
    again.anchor_alive(a.id)
    moved = _ann(a, (0.0, 2.0, 0.0))                           # the anchor was moved between the runs
    assert again.add_anchor(*moved, alive=True) is None
    assert np.allclose(again.anchors[a.id].enu_m, SC.anchor_enu(a) + [0.0, 2.0, 0.0], atol=1e-6)
