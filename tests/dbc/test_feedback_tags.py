"""dbc.feedback_auth: POS_FB's tag over the sample and the controller's session."""

from __future__ import annotations

import can

from dbc.codec import Codec
from dbc.enums import SensorStatus, Status
from dbc.feedback_auth import FeedbackSigner, FeedbackVerifier

KEY = b"rac-bench development key public"
OTHER_KEY = bytes(range(16))
SESSION = 0x123456789  # a controller's sync_fv_high


class Sensor:
    """A signing sensor node: PRES_FB, then POS_FB tagged over it."""

    def __init__(self, key: bytes = KEY, now_s: float | None = None) -> None:
        self.codec = Codec.load(secoc_key=key)
        self.signer = FeedbackSigner(key, self.codec, now_s)

    def sample(self, y: float, p1: float = 35e5) -> list[can.Message]:
        pres = self.codec.encode_pressures(p1, 34e5, 70e5)
        pos = self.signer.sign(lambda s: self.codec.encode("POS_FB", s),
                               {"pos_status": SensorStatus.OK, "position": y}, pres)
        return [pres, pos]


class Controller:
    """The controller's receiving side: the codec's receiver, then the verifier."""

    def __init__(self, key: bytes = KEY) -> None:
        codec = Codec.load(secoc_key=key)
        self.rx = codec.receiver()
        self.auth = FeedbackVerifier(key, codec)

    def feed(self, msg: can.Message) -> Status:
        r = self.rx.decode(msg)
        if r.name == "PRES_FB":
            self.auth.pressures(r, msg.data)
            return r.status
        if r.name == "POS_FB":
            return self.auth.position(r, msg.data)
        return self.auth.announce(r, msg.data)

    def sample(self, frames: list[can.Message]) -> Status:
        return [self.feed(m) for m in frames][-1]


def _started(sensor: Sensor, ctl: Controller, session: int = SESSION) -> None:
    ctl.auth.challenge(session)
    sensor.signer.challenge(session)
    assert ctl.feed(sensor.signer.announce()) is Status.OK


def test_a_signed_pair_verifies_and_each_of_its_bytes_counts() -> None:
    sensor, ctl = Sensor(), Controller()
    _started(sensor, ctl)
    for i in range(40):  # over the counter's wrap
        assert ctl.sample(sensor.sample(1e-3 * i)) is Status.OK
    counter = sensor.codec.next_counter("PRES_FB")
    _, pos = sensor.sample(0.01)
    other = Codec.load()
    other.set_next_counter("PRES_FB", counter)
    forged = other.encode_pressures(36e5, 34e5, 70e5)  # in place of this sample's PRES_FB
    assert ctl.feed(forged) is Status.OK  # intact: held, not used
    assert ctl.feed(pos) is Status.AUTH_ERROR  # the tag covers the PRES_FB's bytes
    assert ctl.auth.auth_errors == 1
    assert ctl.sample(sensor.sample(0.02)) is Status.OK  # the genuine stream goes on


def test_a_forged_pos_fb_is_rejected_and_the_genuine_stream_goes_on() -> None:
    sensor, ctl = Sensor(), Controller()
    _started(sensor, ctl)
    assert ctl.sample(sensor.sample(0.0)) is Status.OK
    rogue = Sensor(OTHER_KEY)  # the right counter and CRC, another key
    rogue.codec.set_next_counter("POS_FB", sensor.codec.next_counter("POS_FB"))
    rogue.signer.challenge(SESSION)
    _, forged = rogue.sample(0.15)
    assert ctl.feed(forged) is Status.AUTH_ERROR
    assert ctl.sample(sensor.sample(1e-3)) is Status.OK  # a repeated counter: freshness rules
    assert ctl.auth.auth_errors == 1


def test_a_recording_under_another_session_never_verifies() -> None:
    sensor, old = Sensor(), Controller()
    _started(sensor, old, SESSION - 100)  # recorded under an earlier controller session
    recorded = [sensor.signer.announce()]
    for i in range(30):
        recorded += sensor.sample(1e-3 * i)
    assert {old.feed(m) for m in recorded} == {Status.OK}  # that session took them
    fresh = Controller()  # a new controller, its own session
    fresh.auth.challenge(SESSION)
    verdicts = [fresh.feed(m) for m in recorded]
    assert verdicts[0] is Status.AUTH_ERROR  # the recorded SENSOR_FV
    assert set(verdicts[2::2]) == {Status.NO_FRESHNESS}  # no sensor FV it could trust
    # the genuine sensor announces its FV for the new session: the replay still fails
    sensor.signer.challenge(SESSION)
    assert fresh.feed(sensor.signer.announce()) is Status.OK
    assert {fresh.feed(m) for m in recorded[2::2]} == {Status.AUTH_ERROR}
    assert fresh.auth.fv is None  # nothing of it was authenticated


def test_before_any_session_nothing_verifies() -> None:
    sensor, ctl = Sensor(), Controller()
    assert ctl.sample(sensor.sample(0.0)) is Status.NO_FRESHNESS  # the controller has none
    ctl.auth.challenge(SESSION)
    # the sensor has none yet: its tags are over challenge 0, which no controller announces
    ctl.auth._base = sensor.signer.fv + 1
    assert ctl.sample(sensor.sample(0.0)) is Status.AUTH_ERROR


def test_a_replay_within_the_session_is_refused_by_its_freshness() -> None:
    sensor, ctl = Sensor(), Controller()
    _started(sensor, ctl)
    frames = [sensor.sample(1e-3 * i) for i in range(17)]
    for f in frames[:16]:
        assert ctl.sample(f) is Status.OK
    replayed = frames[0]  # 16 samples old: its counter is the next one
    assert ctl.sample(replayed) is Status.AUTH_ERROR
    assert ctl.sample(frames[15]) is Status.COUNTER_REPEAT  # a duplicate is an E2E repeat
    old_announce = ctl.feed(sensor.signer.announce())
    assert old_announce is Status.OK and ctl.auth.announced == 2
    assert ctl.sample(frames[16]) is Status.OK


def test_the_previous_session_still_verifies_a_frame_in_flight() -> None:
    sensor, ctl = Sensor(), Controller()
    _started(sensor, ctl)
    in_flight = sensor.sample(0.0)  # signed before the sensor saw the next sync
    ctl.auth.challenge(SESSION + 6)
    assert ctl.sample(in_flight) is Status.OK
    sensor.signer.challenge(SESSION + 6)
    assert ctl.sample(sensor.sample(1e-3)) is Status.OK
    ctl.auth.challenge(SESSION + 12)  # two syncs on: the first session no longer verifies
    sensor.signer.challenge(SESSION)  # refused: not above the one in use
    assert sensor.signer.challenge_high == SESSION + 6
    ctl.auth.challenge(SESSION + 18)
    assert ctl.sample(sensor.sample(2e-3)) is Status.AUTH_ERROR
