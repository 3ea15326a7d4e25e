"""Wire messages: an unobserved feature travels as null, a NaN is refused with its field named."""

import msgpack
import numpy as np
import pytest

from common.edge.codec import DecodeError, decode, encode
from common.edge.messages import Detection, RobotStatus


def detection(**kw):
    base = dict(robot_id="R1", t=1.0, epoch=3, anchor_id="A2", anchor_enu_m=(5.9, 0.1, 2.9),
                robot_enu_m=(1.0, 1.0, 0.1), robot_cov_m2=tuple(map(tuple, np.eye(3) * 1e-6)),
                excess_att_db=8.0, phase_nl_rad=0.2, excess_delay_m=None, confidence=0.1, human=False)
    return Detection(**{**base, **kw})


def test_unobserved_delay_round_trips_as_null():
    d = detection()
    back = decode(encode(d), Detection)
    assert back == d and back.excess_delay_m is None
    assert decode(encode(detection(excess_delay_m=0.31)), Detection).excess_delay_m == pytest.approx(0.31)


def test_nan_delay_is_a_clear_error():
    raw = msgpack.unpackb(encode(detection()), raw=False)
    raw["excess_delay_m"] = float("nan")
    with pytest.raises(DecodeError, match="excess_delay_m"):
        decode(msgpack.packb(raw), Detection)


def test_a_link_not_judged_travels_as_such_and_schema_4_is_refused():
    d = detection(judged=False)
    assert decode(encode(d), Detection).judged is False
    assert decode(encode(detection()), Detection).judged is True       # the default
    raw = msgpack.unpackb(encode(detection()), raw=False)
    raw["v"] = 4
    with pytest.raises(DecodeError, match="schema"):
        decode(msgpack.packb(raw), Detection)


def status(**kw):
    base = dict(robot_id="R1", t=1.0, window_s=10.0, period_s=0.1, processed=98, lost=2, busy=0.7,
                epoch_ms_median=40.0, epoch_ms_p95=80.0, epoch_ms_max=120.0, overloaded=True)
    return RobotStatus(**{**base, **kw})


def test_a_robot_status_round_trips_and_says_its_lost_share():
    st = status()
    back = decode(encode(st), RobotStatus)
    assert back == st and back.lost_fraction == 0.02
    idle = status(processed=0, lost=0, epoch_ms_median=None, epoch_ms_p95=None, epoch_ms_max=None, overloaded=False)
    assert decode(encode(idle), RobotStatus).lost_fraction == 0.0


@pytest.mark.parametrize("bad, field", [
    (dict(busy=1.5), "busy"), (dict(lost=-1), "lost"), (dict(window_s=0.0), "window_s"),
    (dict(period_s=float("inf")), "period_s"), (dict(robot_id="R*"), "robot_id"),
    (dict(epoch_ms_p95=200.0), "median <= p95 <= max"),
    (dict(epoch_ms_median=None), "exactly when epochs were processed"),
    (dict(processed=0), "exactly when epochs were processed"),
])
def test_a_bad_robot_status_is_refused_with_its_reason(bad, field):
    raw = msgpack.unpackb(encode(status()), raw=False)
    raw.update(bad)
    with pytest.raises(DecodeError, match=field.replace("(", r"\(")):
        decode(msgpack.packb(raw), RobotStatus)
