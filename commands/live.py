"""``facts live``: style transfer of a live Live Link Face stream on its way into Unreal, and a take sender."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "live"
HELP = "relay a live Live Link Face stream through a streaming model (style transfer on the fly)"
DESCRIPTION = """\
Receive Live Link Face UDP packets (the iPhone app, or --replay), run the model's controls
through a streaming export (facts export-onnx --streaming) frame by frame with the GRU state
carried, and send the same packets on to Unreal: to the listener of its Apple ARKit Face
Support plugin, on the port its project setting LiveLinkPublishingPort names (11111 unless
changed; on one machine with the relay, give Unreal another port than --listen). Head and
eye rotations and everything else the model does not own pass through untouched; the
subject name is kept unless --subject is given. facts transfer redoes a session offline
with the offline export (or the checkpoint), not this streaming one.

A G trained with a viseme path (recipes/stargan.toml) streams only when its path is causal:
train it with net.viseme_causal=true and a V trained with net.viseme_lookahead=0.

Time: each packet's frame time goes on the model's nearest frame; frames in between
(dropped frames, a 30 Hz phone whether its packets say 30/1 or number 60/1 frames in twos)
are fed linear between packets, and a phone whose clock drifts (59.90 fps by its timecodes)
simply lands a packet two frames on now and then. facts transfer follows the same rule, so a
take relayed here and transferred offline give the same values.

Robust to the network: a packet is refused, and counted by why, when it is malformed, has a
wrong value count, a bad frame time, a NaN or infinite value, a blendshape outside -0.5..1.5
or a rotation beyond half a turn (out of range), or is stale (not after the subject's last
frame: a duplicate or late arrival); the status line counts each kind and the end of the
session names the first reason of each. A gap of more than --reset-after seconds resets the
GRU state; each subject has its own. --send is resolved and routed at the start (an error
then, not a silent "relayed 0"); sends that fail later (Unreal not listening yet) are
counted. Listens on 127.0.0.1 unless an address is given (0.0.0.0:11111 hears a phone on the
network; port 0 takes a free port, and the banner shows the one bound).

While it runs, type on standard input:
  style emotion=sad         new target (other axes kept), cross-faded over --fade seconds
  from emotion=neutral      new source style (needed for --strength below 1)
  strength 0.5              blend source -> target
  status                    counters and processing time
  quit                      stop (Ctrl-C too)

--record DIR writes, at the end, every subject's input and output as Live Link Face CSV
takes (DIR/<subject>-000-in.csv, -out.csv; a reset starts -001; a name with characters a
file name cannot hold, or longer than 40, is cleaned and cut and given 8 hex digits of its
hash) and DIR/recording.json, which maps each subject to its files. facts transfer of an
-in.csv gives its -out.csv. A session records at most 256 takes and 216000 frames (an hour
at 60 fps); beyond that packets are still relayed and the end says how many were not kept.

--replay TAKE sends a take as packets paced by its timecodes (dropped frames and drift
kept). Rows where the phone lost the face are sent as frames filled by --lost (interpolate,
the default, as facts transfer fills them; hold; error) or not sent at all (--lost skip);
the banner says which.

examples:
  facts export-onnx runs/g/best.safetensors -o exports/stream.onnx --streaming
  facts live --model exports/stream.v1.onnx --style emotion=happy --from emotion=neutral,actor=A \\
      --strength 0.8 --listen 0.0.0.0:11111 --send 127.0.0.1:11112 --record out/session
  facts live --replay samples/livelinkface/S07-001.csv --send 127.0.0.1:11111
  facts transfer out/session/iPhone-000-in.csv --model exports/stargan.v1.onnx \\
      --style emotion=happy --from emotion=neutral,actor=A --strength 0.8 -o redo.csv
"""

REPLAY_LOST = ("interpolate", "hold", "error", "skip")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, help="a streaming .onnx export (facts export-onnx --streaming)")
    p.add_argument("--style", help="target style, e.g. emotion=happy[,actor=B]")
    p.add_argument("--from", dest="source", default=None, help="source style, e.g. emotion=neutral,actor=A")
    p.add_argument("--strength", type=float, default=1.0, help="0..1 blend from source to target (default 1)")
    p.add_argument("--listen", default="127.0.0.1:11111", help="HOST:PORT to receive on (default 127.0.0.1:11111)")
    p.add_argument("--send", required=True,
                   help="HOST:PORT to send to (Unreal's ARKit Face Support listener: LiveLinkPublishingPort)")
    p.add_argument("--subject", default=None, help="subject name of the packets sent (default: the input's)")
    p.add_argument("--record", type=Path, default=None, help="folder for the session's input and output takes")
    p.add_argument("--fade", type=float, default=0.5, help="seconds to cross-fade a style change (default 0.5)")
    p.add_argument("--reset-after", type=float, default=0.5,
                   help="a frame-time gap (seconds, up to 10) that resets the GRU state (default 0.5)")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default 1)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: quit)")
    p.add_argument("--replay", type=Path, default=None, help="send this take as packets instead of relaying")
    p.add_argument("--speed", type=float, default=1.0, help="--replay speed (1 = the take's rate, 0 = flat out)")
    p.add_argument("--lost", choices=REPLAY_LOST, default="interpolate",
                   help="--replay: rows where tracking was lost are sent filled (interpolate, hold), refused "
                        "(error) or not sent (skip)")


class _Status:
    """The live status line: redrawn in place on a terminal, a line every 10 s elsewhere."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self._n = 0

    def __call__(self, line: str) -> None:
        self._n += 1
        if self.tty:
            sys.stderr.write("\r" + line + "\033[K")
            sys.stderr.flush()
        elif self._n % 10 == 1:
            print(line, file=sys.stderr, flush=True)

    def message(self, line: str) -> None:
        if self.tty:
            sys.stderr.write("\r\033[K")
        print(line, file=sys.stderr, flush=True)


def _check_numbers(args: argparse.Namespace) -> None:
    """Refuse option values that are not finite or out of range (NaN compares false to everything)."""
    import math

    from facts.toolkit.errors import FactsError
    from facts.toolkit.frame_grid import check_reset_after

    check_reset_after(args.reset_after)
    checks = (("--strength", args.strength, 0.0, 1.0), ("--fade", args.fade, 0.0, 60.0),
              ("--speed", args.speed, 0.0, 1000.0),
              ("--duration", 1.0 if args.duration is None else args.duration, 1e-9, math.inf))
    for option, value, lo, hi in checks:
        if not (math.isfinite(value) and lo <= value <= hi):
            upper = "" if math.isinf(hi) else f" and at most {hi:g}"
            raise FactsError(f"{option} must be a number of at least {lo:g}{upper}, got {value!r}")
    if args.threads < 1:
        raise FactsError(f"--threads must be at least 1, got {args.threads}")


def _lost_note(clip, policy: str) -> str | None:
    from facts.toolkit.lost import LOST_KEY, describe_spans

    if LOST_KEY not in clip.extras:
        return None
    spans = describe_spans(clip.extras[LOST_KEY], clip.fps)
    if policy == "skip":
        return f"tracking lost: {spans}: not sent (--lost skip); the relay bridges such gaps as dropped frames"
    how = "linear between the tracked frames around them" if policy == "interpolate" else \
        "each repeating the last tracked frame"
    return f"tracking lost: {spans}: sent as frames filled by --lost {policy} ({how}), as facts transfer fills them"


def _replay(args: argparse.Namespace) -> int:
    from collections import Counter

    from facts.export.live import clip_packets, resolve_address, send_take
    from facts.toolkit.errors import FactsError
    from facts.toolkit.formats import read_clip
    from facts.toolkit.lost import lost_mask

    if args.model or args.style:
        raise FactsError("--replay sends a take as Live Link Face packets; it takes no --model or --style")
    send = resolve_address(args.send, "--send", sending=True)
    clip = read_clip(args.replay, lost="interpolate" if args.lost == "skip" else args.lost)
    packets = clip_packets(clip, args.subject or args.replay.stem)
    note = _lost_note(clip, args.lost)
    if args.lost == "skip":
        packets = [p for p, lost in zip(packets, lost_mask(clip.extras, clip.n_frames)) if not lost]
    print(f"sending {len(packets)} frames of {args.replay} at {clip.fps:g} fps"
          f"{f' x{args.speed:g}' if args.speed > 0 else ' (flat out)'} to {send}", file=sys.stderr)
    if note:
        print(note, file=sys.stderr)
    errors: Counter = Counter()
    n = send_take(packets, send, args.speed, errors=errors)
    failed = "".join(f"; {k} failed: {why}" for why, k in errors.items())
    print(f"sent {n} packets to {send}{failed}")
    return 0


def _read_stdin(lines) -> None:
    try:
        for line in sys.stdin:
            lines.put(line)
    except (OSError, ValueError):  # no readable standard input (a service, a test): no commands
        return


def run(args: argparse.Namespace) -> int:
    import queue
    import threading

    from facts.export.backends import open_streaming
    from facts.export.live import Recorder, Relay, open_sender, open_socket, resolve_address, serve
    from facts.export.transfer import parse_style
    from facts.toolkit.errors import FactsError

    _check_numbers(args)
    if args.replay is not None:
        return _replay(args)
    if args.model is None or args.style is None:
        raise FactsError("facts live needs --model (a streaming export) and --style (or --replay TAKE)")
    listen = resolve_address(args.listen, "--listen", sending=False)
    send = resolve_address(args.send, "--send", sending=True)
    open_sender(send).close()  # no route to it: one error line now
    gen = open_streaming(args.model, args.threads)
    status = _Status()
    recorder = Recorder(args.record, warn=status.message) if args.record else None
    relay = Relay(gen, parse_style(args.style), parse_style(args.source, "--from") if args.source else None,
                  args.strength, subject=args.subject, fade=args.fade, reset_after=args.reset_after,
                  recorder=recorder, warn=status.message)
    sock = open_socket(listen.pair)
    bound_ip, bound_port = sock.getsockname()[:2]
    where = f"{bound_ip}:{bound_port}" + (" (every interface)" if bound_ip == "0.0.0.0" else "")
    commands: queue.Queue[str] = queue.Queue()
    threading.Thread(target=_read_stdin, args=(commands,), daemon=True).start()
    status.message(f"relaying {where} -> {send} through {args.model} ({relay.style_text()}); type 'quit' to stop")
    try:
        serve(relay, sock, send, duration=args.duration, commands=commands, on_reply=status.message,
              on_status=status)
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    status.message(relay.stats.line(last=None))
    for line in relay.stats.reasons():
        status.message(line)
    failed = False
    if recorder is not None:
        paths = recorder.write()
        print(f"wrote {len(paths)} takes to {args.record}/ (subjects and their files: {args.record}/recording.json)")
        left_out = recorder.left_out_line()
        if left_out:
            status.message(left_out)
        for problem in recorder.failures:
            status.message(f"facts live: error: not recorded: {problem}")
        failed = bool(recorder.failures)
    print(f"relayed {relay.stats.sent} of {relay.stats.received} packets")
    return 1 if failed else 0
