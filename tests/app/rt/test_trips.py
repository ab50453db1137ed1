"""A trip in words: each cause names its check's threshold; the document names the trip it describes."""

from __future__ import annotations

from app.control.gains import model_vector
from app.control.layout import FAULT_NAMES, Fault, M
from app.rt import trips
from app.rt.safety import supervisor_config
from drivers.params import JointParams


def test_every_cause_is_described_with_its_threshold() -> None:
    p = JointParams()
    m, q = model_vector(p), supervisor_config(p, timeout_s=0.02)
    texts = {f: trips.describe(int(f), m, q) for f in Fault if f != Fault.NONE}
    assert all(t and not t.startswith("fault ") for t in texts.values())
    assert len(set(texts.values())) == len(texts)  # no two causes read alike
    assert "20 ms" in texts[Fault.SENSOR_TIMEOUT] and "0.25 s" in texts[Fault.FROZEN_ENCODER]
    assert f"±{m[M.PHIMAX]:.3f} rad" in texts[Fault.ANGLE_LIMIT]
    # a driver's own words, for the trips its ERROR caused; the simulator's only driver error
    assert trips.describe(int(Fault.DRIVER), m, q, "sending to 127.0.0.1:9 failed (Connection refused)") == (
        "the driver reported an error: sending to 127.0.0.1:9 failed (Connection refused)")  # fmt: skip
    assert "not finite" in trips.describe(int(Fault.DRIVER), m, q, simulated=True)
    assert trips.describe(99, m, q) == "fault 99"


def test_a_published_description_counts_only_for_the_trip_it_describes() -> None:
    doc = trips.encode(int(Fault.ESTOP), 1.2345, "an emergency stop").decode()
    assert trips.decode(doc, int(Fault.ESTOP), 1.2345) == "an emergency stop"
    assert trips.decode(doc, int(Fault.ESTOP), 2.0) is None  # an older trip's
    assert trips.decode(doc, int(Fault.DRIVER), 1.2345) is None
    for bad in ("", "{", "[]", '{"fault": 4, "t_s": "x"}', '{"fault": 4, "t_s": 1.2345, "detail": 3}'):
        assert trips.decode(bad, int(Fault.ESTOP), 1.2345) is None
    assert trips.sentence(int(Fault.ESTOP), 1.25, "x") == f"{FAULT_NAMES[Fault.ESTOP]} at 1.250 s: x"
    assert trips.sentence(int(Fault.ESTOP), 1.0, None) == "estop at 1.000 s"
