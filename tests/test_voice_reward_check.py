"""The default recogniser refuses a reward the keyword spotter hears as the opposite one (issue 16).

A fresh listener's pocketsphinx grammar hears Piper's "good" as "bad" with
confidence 0.92-1.0 (at 100-175 wpm): without the check `palro listen` publishes a reward of
the wrong sign, which the coordinator writes into the Q table.
"""

import json
import os
import subprocess

import pytest

from palro_svc.voice.audio import write_wav
from palro_svc.voice.assemble import make_recognizer
from palro_svc.voice.recognizer import Recognizer, RecognizerConfig, RewardChecked, Segmenter, Vocabulary
from palro_svc.voice.synth import Voice, pad, speak
from tests.conftest import PALRO, ROOT, free_port

SLOW_GOOD = ("good", Voice("joe", 110, engine="piper"))  # the first file of the run


def heard(x, **cfg):
    """What a fresh listener's recogniser makes of one recording (the
    grammar's cepstral normalisation adapts from one utterance to the next:
    a fresh one for each keeps the cases independent of their order)."""
    from palro_svc.voice.audio import blocks_of
    from palro_svc.voice.kws import level

    seg = Segmenter(make_recognizer(Vocabulary(), RecognizerConfig(**cfg)))
    res = []
    for b in blocks_of(level(x)):
        res += seg.push(b)
    return res + seg.flush()


@pytest.mark.timeout(180)
def test_a_reward_of_the_wrong_sign_is_refused_and_right_ones_pass():
    assert isinstance(make_recognizer(Vocabulary(), RecognizerConfig()), RewardChecked)
    assert isinstance(make_recognizer(Vocabulary(), RecognizerConfig(reward_check=False)), Recognizer)
    for speed in (110, 140):
        x = pad(speak("good", Voice("joe", speed, engine="piper")))
        wrong = [r for r in heard(x, reward_check=False) if r.accepted]
        assert [(r.text, r.kind) for r in wrong] == [("bad", "bad")], "the grammar alone hears it as bad"
        res = heard(x)
        assert not any(r.accepted for r in res) and [r.reason for r in res] == ["opposite reward"]
    right = [("bad", Voice("joe", 125, engine="piper")), ("bad", Voice("joe", 160, engine="piper")),
             ("good", Voice("en-us", 150)), ("bad", Voice("en-gb+m3", 175, 40))]
    for text, voice in right:
        res = heard(pad(speak(text, voice)))
        assert [(r.text, r.kind) for r in res if r.accepted] == [(text, text)], (text, voice, res)
    # An instruction is not a reward: it is never checked.
    res = heard(pad(speak("raise both hands", Voice("joe", 160, engine="piper"))))
    assert [r.text for r in res if r.accepted] == ["raise both hands"]


def test_no_check_when_the_spotter_does_not_know_a_reward_phrase():
    # "well done" is not one of the shipped spotter's phrases: adapting it takes minutes.
    rec = make_recognizer(Vocabulary(good=["good", "well done"]), RecognizerConfig())
    assert isinstance(rec, Recognizer)


@pytest.mark.timeout(180)
def test_palro_listen_files_reports_the_refusal(tmp_path):
    write_wav(tmp_path / "a_slow_good.wav", pad(speak(*SLOW_GOOD)))
    write_wav(tmp_path / "b_bad.wav", pad(speak("bad", Voice("joe", 160, engine="piper"))))

    # No router: the lines are printed, nothing is published (issue 16, part 3).
    env = dict(os.environ, PALRO_CONNECT=f"tcp/127.0.0.1:{free_port()}", PALRO_MODE="client",
               PALRO_DATA=str(tmp_path / "data"))

    def lines(*extra):
        r = subprocess.run(PALRO + ["listen", "--wav-dir", str(tmp_path), "--json", *extra], env=env, cwd=ROOT,
                           capture_output=True, text=True, timeout=150)
        assert r.returncode == 0, r.stderr[-1500:]
        return [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]

    got = lines()
    assert [(x["file"].rsplit("/", 1)[-1], x["published"], x["reason"]) for x in got] == [
        ("a_slow_good.wav", None, "opposite reward"), ("b_bad.wav", None, None)], got
    assert got[1]["text"] == "bad" and got[1]["kind"] == "bad"
    without = lines("--no-reward-check")
    assert without[0]["text"] == "bad", "without the check the slow good is taken as bad"


@pytest.mark.timeout(180)
def test_the_wrong_sign_reward_never_reaches_the_bus(stack, tmp_path):
    import threading
    import time

    from palro.v1 import coordinator_pb2
    from palro_svc import bus
    from palro_svc.bus.keys import RobotKeys
    from tests.conftest import wait_for

    slow_good, bad = tmp_path / "a_slow_good.wav", tmp_path / "b_bad.wav"
    write_wav(slow_good, pad(speak(*SLOW_GOOD)))
    write_wav(bad, pad(speak("bad", Voice("joe", 160, engine="piper"))))
    got: list = []
    lock = threading.Lock()
    with bus.open_session(stack.bus_config()) as s:
        bus.subscribe(s, RobotKeys("r1").reward, coordinator_pb2.Reward,
                      lambda m: (lock.acquire(), got.append((m.value, m.utterance)), lock.release()))
        r = stack.run("listen", str(slow_good), str(bad), "--json", timeout=120)
        assert r.returncode == 0, r.stderr[-1500:]
        wait_for(lambda: len(got) >= 1, 10, 0.05, "the reward for b_bad.wav")
        time.sleep(0.5)   # anything else would have arrived by now
        with lock:
            checked = list(got)
        got.clear()
        # The same files without the check: the slow "good" goes out as bad.
        r = stack.run("listen", str(slow_good), str(bad), "--json", "--no-reward-check", timeout=120)
        assert r.returncode == 0, r.stderr[-1500:]
        wait_for(lambda: len(got) >= 2, 10, 0.05, "both rewards")
        with lock:
            unchecked = list(got)
    assert checked == [(-0.1, "bad")]
    assert sorted(unchecked) == [(-0.1, "bad"), (-0.1, "bad")]
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert [d["published"] for d in lines] == ["reward -0.1", "reward -0.1"]
