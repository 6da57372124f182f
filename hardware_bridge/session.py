"""`hardware_bridge session PLAN.json --out DIR`: the paper's protocol, trial by trial.

The steps come from the plan (`hardware_bridge.plan`). Before each step the session says what
comes next and waits for the operator: Enter starts it, `s` skips it, `q` stops the session.
With `--yes` it counts the plan's `rest_s` down between steps instead. The MVC and NE steps are
manual (the lab captures EMG; NE plays the metronome for `trial_s`, without the bridge); ZA and
the profile trials are `run` with the session's options (`--transparent` for ZA). A trial that
trips is marked failed with its reason; the operator can repeat it at once (with `--yes` the
session stops instead: a fault on a person wants a look, not an automatic retry). A session
stopped part-way (`q`, Ctrl-C, a trip) continues with `--resume` from its first unfinished step.
A plan that has grown by trials at its end since (the recorded order is a prefix of the new one,
as when `sweeps/hilo.py next` appends its next profile) resumes too, with the longer order.

Nothing written is ever overwritten: a repeated attempt gets its own files
(`trial_03_RMS_80_rep1_try2.csv`), and a file already in `DIR` moves the attempt number on.

Files in `DIR`:

- `plan.json`: the plan as given (its profiles are in every trial's sidecar);
- `order.csv`: every step in order, with its EMG capture name and bridge log (first attempt);
- `attempts.csv`: one row per attempt as it ends, appended and synced (status `done`, `failed`,
  `stopped`, `skipped`, `error`): what `--resume` reads;
- each trial's CSV log and sidecar (`trial_03_RMS_80_rep1.csv`, `….csv.json`), and each NE
  step's beats (`trial_01_NE_80_beats.csv`);
- `emg/`: where the lab saves each capture under the name the session gives it;
- `session.json`: the EMG session manifest (`jaxswing.session/1`) that
  `sweeps/hardware_compare.py` reads, rewritten after every step.

Exit status: 0 every step finished, or the operator stopped the session (q, Ctrl-C); 2 bad
input (one line); 3 the session ended on a trip; 1 internal error.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from hardware_bridge import __version__, runner
from hardware_bridge import plan as plan_mod
from hardware_bridge.errors import BadInputError
from hardware_bridge.metronome import BeatState, open_metronome, parse_metronome, step_beat
from hardware_bridge.motor_config import load_motor_config
from hardware_bridge.sidecar import utc_now

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_TRIP = 0, 1, 2, 3
MANIFEST_SCHEMA = "jaxswing.session/1"
ORDER_COLUMNS = (
    "step",
    "name",
    "kind",
    "profile",
    "profile_file",
    "freq_factor",
    "frequency_hz",
    "repeat",
    "duration_s",
    "emg",
    "log",
)
ATTEMPT_COLUMNS = (
    "step",
    "name",
    "attempt",
    "status",
    "exit_status",
    "reason",
    "log",
    "emg",
    "started_utc",
    "ended_utc",
)
FINISHED = ("done", "skipped")
NE_TICK_S = 0.001  # the NE metronome's own loop: beats to within a millisecond


def say(message: str) -> None:
    print(f"hardware_bridge session: {message}", file=sys.stderr, flush=True)


class _Quit(Exception):
    """The operator stopped the session (q, Ctrl-C or SIGTERM between trials)."""


# --- files ----------------------------------------------------------------------------------------
def _stem(step: plan_mod.Step, attempt: int) -> str:
    return step.name if attempt == 1 else f"{step.name}_try{attempt}"


def _emg_name(step: plan_mod.Step, attempt: int = 1) -> str:
    return f"emg/{_stem(step, attempt)}.csv"


def _log_name(step: plan_mod.Step, attempt: int = 1) -> str | None:
    return None if step.manual else f"{_stem(step, attempt)}.csv"


def _files_of(step, attempt) -> list[str]:
    files = [_emg_name(step, attempt)]
    if step.manual:
        files.append(f"{_stem(step, attempt)}_beats.csv")
    else:
        log = _log_name(step, attempt)
        files += [log, f"{log}.json"]
    return files


def order_rows(plan: plan_mod.Plan, steps) -> list[dict]:
    rows = []
    for s in steps:
        timed = s.kind != "mvc"
        rows.append(
            {
                "step": str(s.number),
                "name": s.name,
                "kind": s.kind,
                "profile": s.profile_name or "",
                "profile_file": "" if s.profile_index is None else _profile_entry(plan, s),
                "freq_factor": "" if s.freq_factor is None else f"{s.freq_factor:g}",
                "frequency_hz": "" if s.frequency_hz is None else f"{s.frequency_hz:.6g}",
                "repeat": "" if s.repeat is None else str(s.repeat),
                "duration_s": f"{plan.trial_s:g}" if timed else "",
                "emg": _emg_name(s),
                "log": _log_name(s) or "",
            }
        )
    return rows


def _profile_entry(plan, step) -> str:
    return plan.profile_entries[step.profile_index]


def _write_csv_new(path: Path, columns, rows) -> None:
    with open(path, "x", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


class Journal:
    """`attempts.csv`: appended one row per attempt, synced, so a crash loses nothing."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict] = _read_csv(path) if path.exists() else []
        if not path.exists():
            _write_csv_new(path, ATTEMPT_COLUMNS, [])

    def append(self, row: dict) -> None:
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, ATTEMPT_COLUMNS, lineterminator="\n").writerow(row)
            f.flush()
            os.fsync(f.fileno())
        self.rows.append(row)

    def attempts_of(self, name: str) -> list[dict]:
        return [r for r in self.rows if r["name"] == name]

    def finished(self, name: str) -> bool:
        attempts = self.attempts_of(name)
        return bool(attempts) and attempts[-1]["status"] in FINISHED

    def last_done(self, name: str) -> dict | None:
        done = [r for r in self.attempts_of(name) if r["status"] == "done"]
        return done[-1] if done else None


def _next_attempt(out: Path, journal: Journal, step) -> int:
    attempt = 1 + max((int(r["attempt"]) for r in journal.attempts_of(step.name)), default=0)
    # A file without its journal row (power lost mid-trial) still moves the number on.
    while any((out / f).exists() for f in _files_of(step, attempt)):
        attempt += 1
    return attempt


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _write_json_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


# --- the manifest ---------------------------------------------------------------------------------
def build_manifest(plan: plan_mod.Plan, steps, journal: Journal, simulated: bool) -> dict:
    """The EMG session manifest (`jaxswing.session/1`) for `sweeps/hardware_compare.py`.

    Every capture has the name the session gave it under `emg/`; a trial repeated after a trip
    names its last completed attempt. Profile trials list `files` (EMG, one per completed
    repeat) and `bridge_logs` beside them; ZA's logs are in `baseline_logs`. A baseline the
    plan does not run still gets a capture name, because eq. 5 needs both baselines: the lab
    captures it outside the session and saves it there.
    """

    def done_attempt(step) -> int | None:
        row = journal.last_done(step.name)
        return None if row is None else int(row["attempt"])

    by_name = {s.name: s for s in steps}
    mvc = {s.muscle: _emg_name(s, done_attempt(s) or 1) for s in steps if s.kind == "mvc"}
    baselines: dict[str, dict[str, str]] = {"NE": {}, "ZA": {}}
    baseline_logs: dict[str, dict[str, str]] = {"ZA": {}}
    freqs = sorted({s.freq_factor for s in steps if s.kind == "profile"})
    for s in steps:
        if s.kind in ("NE", "ZA"):
            attempt = done_attempt(s) or 1
            baselines[s.kind][f"{s.freq_factor:g}"] = _emg_name(s, attempt)
            if s.kind == "ZA" and done_attempt(s) is not None:
                baseline_logs["ZA"][f"{s.freq_factor:g}"] = _log_name(s, attempt)
    for kind in ("NE", "ZA"):
        for k in freqs:
            baselines[kind].setdefault(f"{k:g}", f"emg/{kind}_{plan_mod.percent_of(k)}.csv")

    trials = []
    for i, prof in enumerate(plan.profiles):
        repeats = sorted(
            (s for s in steps if s.kind == "profile" and s.profile_index == i),
            key=lambda s: s.repeat,
        )
        files, logs = [], []
        for s in repeats:
            attempt = done_attempt(s)
            if attempt is not None:
                files.append(_emg_name(s, attempt))
                logs.append(_log_name(s, attempt))
        if files:
            trials.append(
                {
                    "profile": prof.name,
                    "freq_factor": round(prof.frequency_factor, 6),
                    "files": files,
                    "bridge_logs": logs,
                }
            )
    complete = all(journal.finished(name) for name in by_name)
    return {
        "schema": MANIFEST_SCHEMA,
        "subject": plan.subject,
        "synthetic": simulated,
        "mvc": mvc,
        "baselines": baselines,
        "baseline_logs": baseline_logs,
        "trials": trials,
        "session": {
            "plan": "plan.json",
            "order": "order.csv",
            "attempts": "attempts.csv",
            "complete": complete,
            "simulated": simulated,
            "bridge_version": __version__,
            "not_in_plan": [b for b in ("NE", "ZA") if b not in plan.baselines],
        },
    }


# --- the operator ---------------------------------------------------------------------------------
def _stdin_line(prompt: str) -> str:
    print(prompt, end="", file=sys.stderr, flush=True)
    line = sys.stdin.readline()
    if not line:  # stdin closed: nobody to confirm the next trial
        return "q"
    return line


def _describe(plan, step, attempt, total) -> str:
    head = f"next: step {step.number}/{total} {_stem(step, attempt)}"
    if step.kind == "mvc":
        muscle = {"rf": "rectus femoris", "bf": "biceps femoris"}[step.muscle]
        what = f"MVC of the {muscle} (manual: no bridge run)"
    elif step.kind == "NE":
        what = (
            f"NE, no exoskeleton, {step.freq_factor:g} x NF ({step.frequency_hz:.4g} Hz), "
            f"{plan.trial_s:g} s to the metronome (manual: no bridge run)"
        )
    elif step.kind == "ZA":
        what = (
            f"ZA, exoskeleton unpowered (transparent), {step.freq_factor:g} x NF "
            f"({step.frequency_hz:.4g} Hz), {plan.trial_s:g} s"
        )
    else:
        what = (
            f"{step.profile_name} at {step.freq_factor:g} x NF ({step.frequency_hz:.4g} Hz), "
            f"repeat {step.repeat} of {plan.repeats}, {plan.trial_s:g} s "
            f"({_profile_entry(plan, step)})"
        )
    return f"{head}: {what}; EMG capture {_emg_name(step, attempt)}"


# --- the session ----------------------------------------------------------------------------------
@dataclasses.dataclass
class _Session:
    args: argparse.Namespace
    plan: plan_mod.Plan
    steps: list
    out: Path
    journal: Journal
    clock: object
    sleep: object
    read_line: object
    last_failed: bool = False

    def trial_options(self, step, attempt) -> argparse.Namespace:
        options = argparse.Namespace(**vars(self.args))
        options.profile = str(self.plan.profile_files[step.profile_index])
        options.duration = self.plan.trial_s
        options.log = str(self.out / _log_name(step, attempt))
        options.transparent = step.kind == "ZA"
        options.sim_report = None
        options.command_line = [*self.args.command_line, f"# trial {_stem(step, attempt)}"]
        return options

    def write_manifest(self) -> None:
        doc = build_manifest(self.plan, self.steps, self.journal, self.args.sim)
        _write_json(self.out / "session.json", doc)

    def record(self, step, attempt, status, exit_status, reason, started):
        self.journal.append(
            {
                "step": step.number,
                "name": step.name,
                "attempt": attempt,
                "status": status,
                "exit_status": "" if exit_status is None else exit_status,
                "reason": " ".join(str(reason).split()),
                "log": _log_name(step, attempt) or "",
                "emg": _emg_name(step, attempt),
                "started_utc": started,
                "ended_utc": utc_now(),
            }
        )
        self.write_manifest()

    def ask(self, prompt: str, enter: str = "start") -> str:
        while True:
            line = self.read_line(f"{prompt} [Enter] {enter}, s skip, q stop: ")
            answer = line.strip().lower()
            if answer in ("", "s", "q"):
                return {"": "start", "s": "skip", "q": "quit"}[answer]
            say(f"unknown answer {answer!r}")

    def rest(self) -> None:
        remaining = self.plan.rest_s
        if remaining <= 0:
            return
        say(f"rest {remaining:g} s (Ctrl-C stops the session)")
        end = self.clock() + remaining
        while (left := end - self.clock()) > 0:
            print(f"\r  {math.ceil(left):4d} s ", end="", file=sys.stderr, flush=True)
            self.sleep(min(1.0, left))
        print(file=sys.stderr, flush=True)

    def play_ne(self, step, attempt) -> str:
        """The NE step: the metronome for `trial_s`, its beats written like a log's."""
        spec = parse_metronome(self.args.metronome)
        metronome, note = open_metronome(spec, self.args.sim, self.args.estop_gpio)
        if note:
            say(note)
        path = self.out / f"{_stem(step, attempt)}_beats.csv"
        period = 1.0 / step.frequency_hz
        state = BeatState()
        try:
            with open(path, "x", buffering=1, newline="\n", encoding="utf-8") as f:
                f.write("beat,t_s\n")
                t0 = self.clock()
                while (t_s := self.clock() - t0) < self.plan.trial_s:
                    state, beat = step_beat(state, t_s, period, NE_TICK_S)
                    if beat:
                        metronome.beat(t_s)
                        f.write(f"{state.next_index - 1},{t_s:.6f}\n")
                    metronome.cycle(t_s)
                    self.sleep(NE_TICK_S)
        finally:
            metronome.close()
        return f"metronome {spec} for {self.plan.trial_s:g} s, beats in {path.name}"

    def perform(self, step, attempt) -> tuple[str, int | None, str]:
        """Run one attempt of a step; return (status, exit status, reason)."""
        if step.kind == "mvc":
            if self.args.yes:
                return "done", None, "manual: listed (not awaited with --yes)"
            return "done", None, "manual: confirmed by the operator"
        if step.kind == "NE":
            return "done", None, self.play_ne(step, attempt)
        outcome = runner.run(self.trial_options(step, attempt))
        if outcome.status == EXIT_OK and outcome.reason == "duration":
            return "done", outcome.status, "duration reached"
        if outcome.status == EXIT_OK:
            return "stopped", outcome.status, f"stopped before the end ({outcome.reason})"
        if outcome.status == EXIT_TRIP:
            return "failed", outcome.status, outcome.fault or outcome.reason
        if outcome.status == EXIT_BAD_INPUT:
            return "error", outcome.status, "bad input (see the line above)"
        return "error", outcome.status, "internal error (see the traceback above)"

    def run(self) -> int:
        total = len(self.steps)
        rest_due = False  # a rest follows a swinging step, not an MVC listed with --yes
        for step in self.steps:
            if self.journal.finished(step.name):
                continue
            while True:
                attempt = _next_attempt(self.out, self.journal, step)
                say(_describe(self.plan, step, attempt, total))
                if self.args.yes:
                    if rest_due:
                        self.rest()
                    choice = "start"
                elif step.kind == "mvc":
                    choice = self.ask("capture it now;", enter="when done")
                else:
                    choice = self.ask("ready?")
                rest_due = step.kind != "mvc"
                if choice == "quit":
                    raise _Quit()
                started = utc_now()
                if choice == "skip":
                    self.record(step, attempt, "skipped", None, "skipped by the operator", started)
                    self.last_failed = False
                    break
                status, exit_status, reason = self.perform(step, attempt)
                self.record(step, attempt, status, exit_status, reason, started)
                self.last_failed = status == "failed"
                if status == "done":
                    say(f"{_stem(step, attempt)} done: {reason}")
                    break
                if status == "stopped":
                    say(f"{_stem(step, attempt)} stopped: {reason}")
                    raise _Quit()
                if status == "error":
                    return exit_status
                say(f"{_stem(step, attempt)} FAILED: {reason}")
                if self.args.yes:
                    say("stopping the session after a trip: look at the rig, then --resume")
                    return EXIT_TRIP
                say("Enter repeats it now (a new attempt, new files)")
        say(f"session complete: {self.out / 'session.json'}")
        return EXIT_OK


def _prepare(args) -> tuple[plan_mod.Plan, list]:
    config = load_motor_config(args.motor_config)
    plan = plan_mod.load_plan(args.plan, config.torque_cap_nm)
    parse_metronome(args.metronome)
    for i, file in enumerate(plan.profile_files):
        # Every profile with this session's flags, before the first trial: a flag beyond a cap
        # or a profile the motor cannot play is refused now, not an hour into the session.
        options = argparse.Namespace(**vars(args))
        options.profile, options.duration, options.log = str(file), plan.trial_s, None
        options.transparent, options.sim_report = False, None
        try:
            runner._prepare_run(options)
        except BadInputError as exc:
            raise BadInputError(f"profiles[{i}]", str(exc), str(plan.path)) from None
    return plan, plan_mod.plan_steps(plan)


def _open_dir(args, plan, steps) -> Path:
    out = Path(args.out)
    order = out / "order.csv"
    rows = order_rows(plan, steps)
    if args.resume:
        if not order.exists():
            raise BadInputError("--resume", f"{out} holds no session (no order.csv)")
        recorded = _read_csv(order)
        if rows[: len(recorded)] != recorded:
            raise BadInputError(
                "--resume",
                f"the plan's order differs from {order} (a changed plan or seed?): resume with "
                "the plan that started the session",
            )
        if len(rows) > len(recorded):
            # The plan grew by trials at its end (a human-in-the-loop search appends its next
            # profile): every recorded step keeps its number and name, so the longer order
            # replaces the old one, and the session's copy of the plan follows it.
            tmp = order.with_name(order.name + ".tmp")
            tmp.unlink(missing_ok=True)
            _write_csv_new(tmp, ORDER_COLUMNS, rows)
            os.replace(tmp, order)
            copy = out / "plan.json"
            if copy.resolve() != Path(plan.path).resolve():
                _write_json_text(copy, plan.text)
        return out
    for name in ("order.csv", "attempts.csv", "session.json", "plan.json"):
        if (out / name).exists():
            raise BadInputError(
                "--out", f"{out} already holds a session ({name}): --resume continues it"
            )
    try:
        (out / "emg").mkdir(parents=True, exist_ok=True)
        with open(out / "plan.json", "x", encoding="utf-8") as f:
            f.write(plan.text)
        _write_csv_new(order, ORDER_COLUMNS, rows)
    except OSError as exc:
        raise BadInputError("--out", f"cannot write in {out}: {exc.strerror or exc}") from None
    return out


def _clock(args):
    if args.sim and args.sim_clock == "simulated":
        from hardware_bridge.sim import SimulatedClock

        clock = SimulatedClock()
        return clock, clock.sleep
    return time.monotonic, time.sleep


def run_session(args, read_line=None) -> int:
    """Run (or `--resume`) a session; **returns** the exit status (module docstring).

    `read_line(prompt)` answers the operator's prompts (default: a line from stdin; a closed
    stdin stops the session).
    """
    try:
        plan, steps = _prepare(args)
        out = _open_dir(args, plan, steps)
        journal = Journal(out / "attempts.csv")
    except BadInputError as exc:
        return runner.bad_input(exc)
    clock, sleep = _clock(args)
    session = _Session(args, plan, steps, out, journal, clock, sleep, read_line or _stdin_line)
    session.write_manifest()
    done = sum(journal.finished(s.name) for s in steps)
    say(
        f"subject {plan.subject}: {len(steps)} steps ({done} finished), {plan.order} order"
        + (f" (seed {plan.seed})" if plan.order == "randomised" else "")
        + f", files in {out}"
    )
    previous = signal.signal(signal.SIGTERM, _raise_quit)
    try:
        return session.run()
    except (_Quit, KeyboardInterrupt):
        left = sum(not journal.finished(s.name) for s in steps)
        print(file=sys.stderr)
        say(f"session stopped with {left} steps unfinished; continue with --resume")
        return EXIT_TRIP if session.last_failed else EXIT_OK
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_quit(signum, frame):
    raise _Quit()
