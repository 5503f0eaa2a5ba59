"""`palro listen` (the voice listener) and `palro say` (an instruction typed)."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from palro_cli.common import bus_command, console
from palro_svc import bus as busmod


def _vocab(good: str, bad: str, instructions: str, synonyms: list[str]):
    from palro_svc.errors import BadRequest
    from palro_svc.voice.recognizer import Vocabulary

    def split(s: str) -> list[str]:
        return [p.strip() for p in s.split(",") if p.strip()]

    syn = {}
    for item in synonyms or []:
        if "=" not in item:
            raise BadRequest(f"synonym {item!r}: use HEARD=PHRASE, e.g. 'well done=good'")
        k, v = item.split("=", 1)
        syn[k.strip()] = v.strip()
    return Vocabulary(split(good), split(bad), split(instructions), syn).normalised()


@bus_command
def listen(
    files: Annotated[Optional[list[Path]], typer.Argument(help="WAV files to read instead of the microphone "
                                                          "(no router needed: without one nothing is published); "
                                                          "`enroll` to learn a user's voice", show_default=False)] = None,
    *,
    wav: Annotated[Optional[list[Path]], typer.Option("--wav", help="read WAV files (any rate, any PCM or float "
                                                      "format): --wav a.wav b.wav, or repeated")] = None,
    wav_dir: Annotated[Optional[Path], typer.Option("--wav-dir", help="read every *.wav of a directory")] = None,
    watch: Annotated[Optional[Path], typer.Option("--watch", help="a spool directory: read (and delete) each "
                                                  "*.wav that appears, until stopped (the simulated instructor's input)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="one JSON line per utterance heard")] = False,
    list_devices: Annotated[bool, typer.Option("--list-devices", help="list the audio input devices and exit")] = False,
    device: Annotated[Optional[str], typer.Option(help="microphone device, index or name")] = None,
    realtime: Annotated[bool, typer.Option("--realtime", help="feed files at the speed of speech")] = False,
    threshold: Annotated[Optional[float], typer.Option(help="confidence to accept a phrase, 0..1 "
                                                       "(default: the tuned value, see docs/voice.md)")] = None,
    good: Annotated[str, typer.Option(help="phrases meaning good, comma separated")] = "good",
    bad: Annotated[str, typer.Option(help="phrases meaning bad, comma separated")] = "bad",
    instructions: Annotated[str, typer.Option(help="instructions, comma separated")] =
        "shake a hand,raise both hands,clap your hands",
    synonym: Annotated[Optional[list[str]], typer.Option(help="HEARD=PHRASE, e.g. 'well done=good' (repeatable)")] = None,
    task: Annotated[str, typer.Option(help="the task put into rewards and instructions (empty: the active one)")] = "",
    engine: Annotated[str, typer.Option(help="sphinx (the pocketsphinx grammar) or kws (the keyword spotter "
                                        "trained on synthesised speech; always with --user); see docs/voice.md")]
        = "sphinx",
    user: Annotated[Optional[str], typer.Option(help="use the voice enrolled under this name "
                                                "(`palro listen enroll --user NAME`)")] = None,
    repeats: Annotated[int, typer.Option(help="enroll: recordings per phrase from the microphone (3-5)")] = 3,
    reward_check: Annotated[bool, typer.Option("--reward-check/--no-reward-check",
                                               help="sphinx: refuse a reward the keyword spotter hears as the "
                                               "opposite reward (docs/voice.md)")] = True,
    verify: Annotated[str, typer.Option(help="whisper: publish a reward only when Whisper (trained on recorded "
                                        "speech; pip install 'palro[whisper]') scores its phrase above the near "
                                        "words; empty: no verifier (docs/voice.md)")] = "",
    verify_model: Annotated[Optional[str], typer.Option(help="the verifier's Whisper model: a CTranslate2 model "
                                                        "directory, or a name in the Hugging Face cache "
                                                        "(default $PALRO_WHISPER_MODEL, else tiny.en)")] = None,
    verify_margin: Annotated[Optional[float], typer.Option(help="nats by which the reward's phrase must beat the "
                                                           "best competitor (default: the tuned value)")] = None,
    explain: Annotated[Optional[list[Path]], typer.Option("--explain", help="show what each recogniser heard in "
                                                          "these WAV files, their scores, and why each utterance "
                                                          "was accepted or refused (nothing is published)")] = None,
    bus: busmod.BusConfig,
) -> None:
    """Listen to the instructor: spoken good/bad become Rewards, instructions Instructions, on the bus.

    `palro listen enroll --user NAME` learns one person's voice: it asks for each phrase
    --repeats times (or takes `--wav PHRASE=FILE`, or `--wav-dir DIR` of PHRASE_N.wav files)."""
    from palro_svc.lifecycle import install_stop_signals, setup_logging
    from palro_svc.voice import audio
    from palro_svc.voice.recognizer import RecognizerConfig
    from palro_svc.voice.service import ListenerConfig, run

    if list_devices:
        devices = audio.list_devices()
        if not devices:
            from palro_svc.errors import NotFound

            raise NotFound(f"no audio input device; {audio.NO_MIC_HINT}")
        for d in devices:
            mark = "*" if d["default"] else " "
            console.print(f"{mark} {d['index']:3d}  {d['name']}  ({d['channels']} ch, {d['rate']:.0f} Hz)")
        return
    given = list(wav or []) + list(files or [])
    vocab = _vocab(good, bad, instructions, synonym or [])
    if (files or [])[:1] == [Path("enroll")]:
        return _enroll(vocab, user or "default", list(wav or []) + list(files[1:]), wav_dir, device, repeats)
    files = audio.wav_files(given, wav_dir) if (given or wav_dir) else []
    rc = RecognizerConfig(threshold=threshold, engine=engine, user=user, reward_check=reward_check,
                          verify=verify, verify_model=verify_model, verify_margin=verify_margin)
    if verify == "whisper":
        from palro_svc.voice.whisper import resolve_model

        # Before anything else: a model that cannot be had here is one line, not a bus warning first.
        rc.verify_model = str(resolve_model(verify_model))
    if explain:
        return _explain(list(explain) + files, vocab, rc, as_json)
    setup_logging("listener")
    stop = install_stop_signals()

    def show(h) -> None:
        r = h.result
        if h.error:
            if as_json:
                print(json.dumps({"file": h.source.removeprefix("wav:"), "text": None, "heard": None, "confidence": 0.0,
                                  "published": None, "reason": "unreadable", "error": h.error}), flush=True)
            else:
                console.print(f"{h.source}: not read: {h.error}", highlight=False)
            return
        if as_json:
            print(json.dumps({"file": h.source.removeprefix("wav:"), "text": r.text or None, "heard": r.heard or None,
                              "kind": r.kind or None, "confidence": round(r.confidence, 3), "published": h.published or None,
                              "reason": r.reason or None, "start_s": round(r.start_s, 3), "end_s": round(r.end_s, 3),
                              "latency_ms": None if h.latency_ms != h.latency_ms else round(h.latency_ms, 1),
                              **_checks(r)}), flush=True)
        else:
            what = h.published or f"nothing ({r.reason})"
            console.print(f"{h.source}: heard {r.heard!r} ({r.confidence:.2f}) -> {what}", highlight=False)

    cfg = ListenerConfig(bus=bus, vocab=vocab, recognizer=rc,
                         wav=files, watch=watch, device=device, realtime=realtime, task=task)
    with _progress() as progress:
        run(cfg, stop, show, progress)


def _checks(r) -> dict:
    """The reward check's and the verifier's view, for the JSON line (the whole of it: --explain)."""
    out = {}
    if "reward_check" in r.notes:
        out["reward_check"] = r.notes["reward_check"]
    if "verifier" in r.notes:
        v = r.notes["verifier"]
        out["verifier"] = {k: v[k] for k in ("agreed", "margin", "best", "competitor", "whisper_heard", "ms")}
    return out


def _explain(files: list[Path], vocab, rc, as_json: bool) -> None:
    """`palro listen --explain FILE`: each recogniser's view of each utterance (palro_svc/voice/explain.py)."""
    from palro_svc.voice.explain import explain, render

    for path in files:
        rows = explain(path, vocab, rc)
        if as_json:
            for d in rows:
                print(json.dumps(d), flush=True)
        else:
            render(rows, console)


@contextlib.contextmanager
def _progress():
    """A progress bar on stderr for the keyword model's fine-tuning (a new phrase's first use, an enrolment)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                   TimeElapsedColumn(), console=Console(stderr=True), transient=True)
    tasks: dict = {}

    def update(stage: str, i: int, n: int) -> None:
        if not tasks:
            bar.start()
        if stage not in tasks:
            tasks[stage] = bar.add_task(f"adapting the keyword model: {stage}", total=n)
        bar.update(tasks[stage], completed=i, total=n)

    try:
        yield update
    finally:
        if tasks:
            bar.stop()


def _enroll(vocab, user: str, given: list[Path], wav_dir: Optional[Path], device: Optional[str], repeats: int) -> None:
    """`palro listen enroll`: a user's recordings of each phrase fine-tune the keyword model."""
    from palro_svc.errors import BadRequest
    from palro_svc.voice import kws
    from palro_svc.voice.enroll import collect_files, record_phrases

    phrases = vocab.phrases()
    kws.user_path(user)   # the name is checked before anything is recorded
    if given or wav_dir:
        recordings = collect_files(phrases, given, wav_dir)
    else:
        if not 3 <= repeats <= 5:
            raise BadRequest(f"--repeats must be 3 to 5, not {repeats}")
        recordings = record_phrases(phrases, repeats, device,
                                    lambda p, i: console.print(f"say [bold]{p!r}[/bold] ({i}/{repeats})"))
    with _progress() as progress:
        base = kws.model_for(phrases, None, progress)
        model = kws.enroll(base, recordings, progress=progress)
    path = kws.user_path(user)
    model.save(path)
    n = sum(len(v) for v in recordings.values())
    console.print(f"enrolled {user!r}: {n} recordings of {len(recordings)} phrases; use `palro listen --user {user}`"
                  f" ({path})", highlight=False)


@bus_command
def say(
    text: Annotated[str, typer.Argument(help='an instruction, e.g. "raise both hands", or good / bad')],
    task: Annotated[str, typer.Option(help="the task (empty: the active one)")] = "",
    *,
    bus: busmod.BusConfig,
) -> None:
    """Type what you would say: an instruction, or good/bad (for a terminal without a microphone)."""
    from palro.v1 import coordinator_pb2, voice_pb2
    from palro_svc.bus.keys import RobotKeys
    from palro_svc.errors import BadRequest
    from palro_svc.voice.recognizer import Vocabulary
    from palro_svc.voice.service import REWARD_BAD, REWARD_GOOD

    vocab = Vocabulary().normalised()
    phrase = " ".join(text.lower().split())
    if phrase not in vocab.phrases():
        raise BadRequest(f"{text!r} is not an instruction or a reward: say one of {', '.join(vocab.phrases())}")
    keys = RobotKeys(bus.robot)
    with busmod.open_session(bus) as s:
        now = time.time_ns()
        kind = vocab.kind(phrase)
        if kind == "instruction":
            pub = busmod.publisher(s, keys.voice("instruction"), voice_pb2.Instruction, busmod.EVENT)
            time.sleep(0.3)  # let the subscribers' interest arrive: a late joiner gets no history
            pub.put(voice_pb2.Instruction(stamp_ns=now, text=phrase, heard=phrase, confidence=1.0, source="say", task=task))
        else:
            pub = busmod.publisher(s, keys.reward, coordinator_pb2.Reward, busmod.EVENT)
            time.sleep(0.3)
            value = REWARD_GOOD if kind == "good" else REWARD_BAD
            pub.put(coordinator_pb2.Reward(stamp_ns=now, value=value, source="cli", utterance=phrase, confidence=1.0, task=task))
        time.sleep(0.1)
    console.print(f"said {phrase!r}")


instruct_app = typer.Typer(help="Experiment II: voice instructions mapped to learned behaviours by Q-learning.",
                           invoke_without_command=True, no_args_is_help=False)


def _table_path(table: Optional[Path]) -> Path:
    from palro_svc.paths import data_dir

    return table or data_dir() / "instruct" / "table.json"


@instruct_app.command("learn")
@bus_command
def instruct_learn(
    model: Annotated[str, typer.Option(help="the model whose primitives are the actions (id or latest)")] = "latest",
    actions: Annotated[str, typer.Option(help="primitive names, comma separated, instead of the model's "
                                         "(with --no-play: no trainer needed)")] = "",
    trials: Annotated[int, typer.Option(help="instructions to learn from (0: until Ctrl-C)")] = 30,
    simulate: Annotated[Optional[Path], typer.Option("--simulate", help="the simulated instructor speaks into this "
                                                     "spool directory (run `palro listen --watch DIR` on it)")] = None,
    play: Annotated[bool, typer.Option("--play/--no-play", help="play each tried primitive on the robot")] = True,
    seed: Annotated[Optional[int], typer.Option(help="seed of the ε-greedy choice")] = None,
    table: Annotated[Optional[Path], typer.Option(help="where the learned mapping is written")] = None,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Learn which behaviour each instruction asks for: say (or `palro say`) an instruction, the robot
    tries a behaviour, say good or bad (or `palro reward`)."""
    from palro_svc.coordinator import instructions as instruct
    from palro_svc.coordinator.qlearning import QConfig
    from palro_svc.lifecycle import install_stop_signals, setup_logging
    from palro_svc.voice.simulated import SimulatedInstructor

    setup_logging("instruct")
    stop = install_stop_signals()
    with busmod.open_session(bus) as s:
        names = [a.strip() for a in actions.split(",") if a.strip()]
        model_id = "" if names else model
        if not names:
            from palro_svc.trainer.models import model_info

            info = model_info(s, model)
            names, model_id = [p.name for p in info.primitives], info.model_id
        cfg = instruct.InstructConfig(bus=bus, actions=names, model_id=model_id, q=QConfig(seed=seed), trials=trials,
                                      play=play, table=_table_path(table), stop_when_learned=simulate is not None)
        sim = SimulatedInstructor(simulate, cfg.instructions, instruct.INTENDED, seed=seed or 0) if simulate else None
        if sim is None:
            console.print(f"say an instruction ({', '.join(cfg.instructions)}), then good or bad after the robot's try")

        def show(rec, q):
            r = "no reward" if rec.reward is None else f"R={rec.reward:+g}"
            extra = "" if rec.greedy_right is None else ("   all right now" if rec.greedy_right else "")
            console.print(f"{rec.instruction!r} -> {rec.primitive}{' (explored)' if rec.explored else ''}: {r}{extra}",
                          highlight=False)

        q, hist = instruct.learn(s, cfg, stop, sim, show)
    mapping = instruct.greedy_mapping(q, cfg.actions, cfg.instructions)
    for k, v in mapping.items():
        console.print(f"  {k} -> {v}", highlight=False)
    console.print(f"{len(hist)} trials; mapping written to {cfg.table}")


@instruct_app.callback()
def instruct_main(ctx: typer.Context) -> None:
    """Without a subcommand: `palro instruct run`."""
    if ctx.invoked_subcommand is None:
        instruct_run(play=True, count=0, table=None, bus_connect=None, bus_listen=None, bus_mode=None,
                     bus_zenoh_config=None, bus_robot=None)


@instruct_app.command("run")
@bus_command
def instruct_run(
    play: Annotated[bool, typer.Option("--play/--no-play", help="play the behaviour on the robot")] = True,
    count: Annotated[int, typer.Option(help="stop after this many instructions (0: until Ctrl-C)")] = 0,
    table: Annotated[Optional[Path], typer.Option(help="the learned mapping")] = None,
    *,
    bus: busmod.BusConfig,
) -> None:
    """Listen, and do what is asked with the learned mapping."""
    from palro_svc.coordinator import instructions as instruct
    from palro_svc.lifecycle import install_stop_signals, setup_logging

    setup_logging("instruct")
    stop = install_stop_signals()
    tab = instruct.load_table(_table_path(table))
    with busmod.open_session(bus) as s:
        console.print("waiting for instructions: " + ", ".join(tab["mapping"]))
        instruct.obey(s, tab, bus, stop, play=play, limit=count,
                      on_action=lambda ins, prim: console.print(f"{ins.text!r} ({ins.source}) -> {prim}", highlight=False))
