"""Hostile inputs for every decoder and queryable parser of the site (hypothesis strategies).

Shared by ``bench/fuzz.py`` (100 000 inputs in all) and ``tests/common/test_fuzz.py`` (a few
thousand per decoder).  Each target takes one input and must either return or raise the
error it documents (``DecodeError``, ``ValueError``); anything else is a crash.
"""

from __future__ import annotations

import msgpack
from hypothesis import strategies as st

from common.edge import keys
from common.edge.codec import DecodeError, decode, decode_keyed, decode_map, encode
from common.edge.messages import (AnchorTruth, Announce, Control, Detection, Fix, IntegrityWarning, RobotStatus,
                                  Truth, TxEvent)
from robot.node import history_params

COV = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-4))
#: one valid message of each kind (mutated by the strategies)
VALID = {
    Announce: Announce(site="demo", anchor_id="A1", lat_deg=48.4, lon_deg=-4.5, alt_m=52.9, enu_m=(0.1, 0.1, 2.9),
                       pulse_index=0, pulse_order=4, pulse_knot_s=1e-10, pulse_coefficients=(1.0, -1.0, 0.5),
                       code_seed=1000, period_s=0.1, tx_energy_j=1e-20),
    TxEvent: TxEvent(anchor_id="A1", seq=1, epoch=10, t_tx_ns=10**9),
    Fix: Fix(robot_id="R1", t=1.0, epoch=10, t_tx_ns=10**9, enu_m=(1.0, 1.0, 0.3), lat_deg=48.4, lon_deg=-4.5,
             alt_m=50.3, cov_m2=COV, bias_m=1.0, anchors=("A1", "A2", "A3"), residuals_m=(0.0, 0.0, 0.0),
             estimator="x", solver="x", n_detections=1),
    Detection: Detection(robot_id="R1", t=1.0, epoch=10, anchor_id="A1", anchor_enu_m=(0.1, 0.1, 2.9),
                         robot_enu_m=(1.0, 1.0, 0.3), robot_cov_m2=COV, excess_att_db=1.0, phase_nl_rad=0.1,
                         excess_delay_m=None, confidence=0.5, human=False),
    Truth: Truth(robot_id="R1", epoch=10, enu_m=(1.0, 1.0, 0.3)),
    AnchorTruth: AnchorTruth(anchor_id="A1", enu_m=(0.1, 0.1, 2.9), clock_offset_ns=1000.0),
    Control: Control(cmd="stop"),
    IntegrityWarning: IntegrityWarning(robot_id="R1", t=1.0, anchor_id="A1", kind="moved", excluded=True,
                                       detail="x"),
    RobotStatus: RobotStatus(robot_id="R1", t=1.0, window_s=10.0, period_s=0.1, processed=99, lost=1, busy=0.6,
                             epoch_ms_median=30.0, epoch_ms_p95=60.0, epoch_ms_max=90.0, overloaded=False),
}

_scalar = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                    st.text(max_size=40), st.binary(max_size=40))
_value = st.recursive(_scalar, lambda inner: st.one_of(st.lists(inner, max_size=6),
                                                     st.dictionaries(st.text(max_size=12), inner, max_size=6)),
                      max_leaves=25)


def _packable(v):
    try:
        return msgpack.packb(v, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return msgpack.packb(None)


def payloads(model) -> st.SearchStrategy[bytes]:
    """Bytes for ``model``'s decoder: raw garbage, random msgpack values, the valid message
    with one field replaced by anything, and the valid payload with bytes flipped or cut."""
    good = VALID[model].model_dump(mode="json")
    raw = encode(VALID[model])
    field_swap = st.tuples(st.sampled_from(sorted(good) + ["extra"]), _value).map(
        lambda kv: _packable({**good, kv[0]: kv[1]}))
    flips = st.tuples(st.integers(0, len(raw) - 1), st.integers(0, 255), st.integers(1, len(raw))).map(
        lambda t: (raw[:t[0]] + bytes([t[1]]) + raw[t[0] + 1:])[:t[2]])
    return st.one_of(st.binary(max_size=200), _value.map(_packable), field_swap, flips)


def decode_target(model):
    def run(payload: bytes) -> None:
        try:
            decode(payload, model)
            decode_keyed(payload, model, "uwb/demo/robot/R1/fix", "robot_id" if "robot_id" in model.model_fields
                         else "anchor_id" if "anchor_id" in model.model_fields else "cmd")
        except DecodeError:
            pass
    return run


def map_target(payload: bytes) -> None:
    try:
        decode_map(payload)
    except DecodeError:
        pass


class _Params(dict):
    """A query's parameters as zenoh gives them (a mapping of strings)."""


def params_target(items: dict) -> None:
    since, limit = history_params(_Params(items))
    assert isinstance(since, int) and since >= -1 and 1 <= limit <= 2000


def key_target(text: str) -> None:
    for fn in (keys.parse_alive, keys.parse_id, lambda k: keys.check_id(k)):
        try:
            fn(text)
        except ValueError:
            pass


PARAMS = st.dictionaries(st.sampled_from(["since", "limit", "x"]),
                         st.one_of(st.text(max_size=30), st.integers(-10**30, 10**30).map(str),
                                   st.none()), max_size=3)
KEYS = st.one_of(st.text(max_size=80), st.lists(st.sampled_from(["uwb", "demo", "alive", "robot", "anchor", "cc",
                                                                "R1", "*", "**", "", "A 1"]), max_size=7).map("/".join))

#: every target: name -> (strategy, function)
TARGETS = {**{f"decode {m.__name__}": (payloads(m), decode_target(m)) for m in VALID},
           "decode_map": (st.one_of(st.binary(max_size=200), _value.map(_packable)), map_target),
           "history parameters": (PARAMS, params_target),
           "keys": (KEYS, key_target)}
