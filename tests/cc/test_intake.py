"""The command center's intake (what it believes, epochs kept whole) and its store's transactions."""

from __future__ import annotations

import pytest

from command_center.intake import Intake, Limits, refusal
from command_center.store import Store
from common.edge.codec import encode
from common.edge.messages import Detection, Fix

NOW = 1_400_000_000 * 10**9
LIM = Limits(10**8, (0.0, 0.0, 0.0), (6.0, 6.0, 3.0))
COV = ((1e-4, 0, 0), (0, 1e-4, 0), (0, 0, 1e-4))


def fix(epoch=NOW // 10**8, t_tx=None, robot="R1", enu=(1.0, 1.0, 0.3), n=0, t=None):
    t_tx = epoch * 10**8 + 5 if t_tx is None else t_tx
    return Fix(robot_id=robot, t=NOW / 1e9 if t is None else t, epoch=epoch, t_tx_ns=t_tx, enu_m=enu, lat_deg=48.0,
               lon_deg=-4.0, alt_m=50.0, cov_m2=COV, bias_m=0.0, anchors=("A1", "A2", "A3"),
               residuals_m=(0.0, 0.0, 0.0), estimator="x", solver="x", n_detections=n)


def det(anchor="A1", epoch=NOW // 10**8, robot="R1", where=(1.0, 1.0, 0.3)):
    return Detection(robot_id=robot, t=NOW / 1e9, epoch=epoch, anchor_id=anchor, anchor_enu_m=(0.1, 0.1, 2.9),
                     robot_enu_m=where, robot_cov_m2=COV, excess_att_db=1.0, phase_nl_rad=0.1, excess_delay_m=None,
                     confidence=0.1, human=False)


@pytest.mark.parametrize("rec,why", [
    (fix(robot="R9"), "not a live member"),
    (fix(t=NOW / 1e9 + 60), "in the future"),
    (fix(epoch=NOW // 10**8 + 36000), "in the future"),
    (fix(t_tx=NOW - 10**9), "does not hold its transmit time"),
    (fix(enu=(1e6, 0.0, 0.0)), "outside the site"),
    (det(anchor="A7"), "not known"),
    (det(where=(-30.0, 1.0, 0.3)), "outside the site"),
])
def test_records_it_cannot_believe_are_refused_with_a_reason(rec, why):
    assert why in refusal(rec, NOW, LIM, {"R1"}, {"A1", "A2"})


def test_good_records_are_accepted():
    assert refusal(fix(), NOW, LIM, {"R1"}, {"A1"}) is None
    assert refusal(det(), NOW, LIM, {"R1"}, {"A1"}) is None


def test_an_epoch_is_handed_over_whole_when_its_fix_comes():
    it = Intake(wait_s=5)
    assert it.offer_detection(det("A1"), b"d1", NOW) == []
    assert it.offer_detection(det("A2"), b"d2", NOW) == []
    [(rid, epoch, ep, complete)] = it.offer_fix(fix(n=2), b"f", NOW)
    assert (rid, epoch, complete) == ("R1", NOW // 10**8, True)
    assert sorted(ep.detections) == ["A1", "A2"] and ep.fix[1] == b"f"
    assert it.pending == {}
    # a detection that comes after its fix completes the epoch (two keys need not keep order)
    it.offer_detection(det("A1", epoch=6), b"d", NOW)
    assert it.offer_fix(fix(epoch=6, n=2), b"f", NOW) == []
    [(_, epoch, ep, complete)] = it.offer_detection(det("A2", epoch=6), b"d", NOW)
    assert epoch == 6 and complete and len(ep.detections) == 2
    # a fix that counted more detections than ever came is handed over incomplete after the wait
    it.offer_detection(det("A1", epoch=7), b"d", NOW)
    assert it.offer_fix(fix(epoch=7, n=2), b"f", NOW) == []
    [(_, _, ep, complete)] = it.expire(NOW + 6 * 10**9)
    assert not complete and ep.fix is not None
    # detections whose fix never comes are handed over, incomplete, after the wait
    it.offer_detection(det("A1", epoch=8), b"d", NOW)
    assert it.expire(NOW + 4 * 10**9) == []
    [(_, epoch, ep, complete)] = it.expire(NOW + 6 * 10**9)
    assert epoch == 8 and ep.fix is None and not complete


def test_a_fix_and_its_detections_are_one_transaction(tmp_path):
    st = Store(tmp_path / "cc.sqlite")
    f = fix(n=2)
    got = st.add_epoch("R1", f.epoch, (f.t, encode(f), f.t_tx_ns, 0),
                       [("A1", 1.0, encode(det("A1"))), ("A2", 1.0, encode(det("A2")))])
    assert got == (True, 2)
    # stored once: again, nothing new
    assert st.add_epoch("R1", f.epoch, (f.t, encode(f), f.t_tx_ns, 0), [("A1", 1.0, encode(det("A1")))]) == (False, 0)
    # a failure inside the transaction stores neither half
    bad = [("A3", 1.0, encode(det("A3"))), ("A4", 1.0)]           # a record cut short: the writer fails
    with pytest.raises(ValueError):
        st.add_epoch("R1", f.epoch + 1, (f.t, encode(fix(epoch=f.epoch + 1)), f.t_tx_ns + 10**8, 0), bad)
    assert st.counts() == (1, 2)
    st.close()


def test_a_record_from_the_future_does_not_move_the_fetch_back(tmp_path):
    st = Store(tmp_path / "cc.sqlite")
    f = fix()
    st.add_epoch("R1", f.epoch, (f.t, encode(f), f.t_tx_ns, 0), [])
    far = fix(epoch=f.epoch + 10**6)
    st.add_epoch("R1", far.epoch, (far.t, encode(far), far.t_tx_ns, 0), [])
    assert st.last_epoch("R1") == far.epoch
    assert st.last_epoch("R1", NOW + 10**9) == f.epoch
    assert st.last_epochs(NOW + 10**9) == {"R1": f.epoch}
    st.close()
