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
carried, and send the same packets on to Unreal (a Live Link Face source listening on the
--send port). Head and eye rotations and everything else the model does not own pass
through untouched; the subject name is kept unless --subject is given.

A G trained with a viseme path (recipes/stargan.toml) streams only when its path is causal:
train it with net.viseme_causal=true and a V trained with net.viseme_lookahead=0.

Robust to the network: malformed packets are counted and skipped, duplicate and late frames
dropped by frame time; a gap of more than --reset-after seconds resets the GRU state; each
subject has its own. Listens on 127.0.0.1 unless an address is given (use 0.0.0.0:11111 to
hear a phone on the network).

While it runs, type on standard input:
  style emotion=sad         new target (other axes kept), cross-faded over --fade seconds
  from emotion=neutral      new source style (needed for --strength below 1)
  strength 0.5              blend source -> target
  status                    counters and processing time
  quit                      stop (Ctrl-C too)

--record DIR writes, at the end, every subject's input and output as Live Link Face CSV
takes (DIR/<subject>-000-in.csv, -out.csv; a reset starts -001), so a session can be
re-done offline with facts transfer.

examples:
  facts export-onnx runs/g/best.safetensors -o exports/stream.onnx --streaming
  facts live --model exports/stream.v1.onnx --style emotion=happy --from emotion=neutral,actor=A \\
      --strength 0.8 --listen 0.0.0.0:11111 --send 127.0.0.1:11112 --record out/session
  facts live --replay samples/livelinkface/S07-001.csv --send 127.0.0.1:11111
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, help="a streaming .onnx export (facts export-onnx --streaming)")
    p.add_argument("--style", help="target style, e.g. emotion=happy[,actor=B]")
    p.add_argument("--from", dest="source", default=None, help="source style, e.g. emotion=neutral,actor=A")
    p.add_argument("--strength", type=float, default=1.0, help="0..1 blend from source to target (default 1)")
    p.add_argument("--listen", default="127.0.0.1:11111", help="HOST:PORT to receive on (default 127.0.0.1:11111)")
    p.add_argument("--send", required=True, help="HOST:PORT to send to (Unreal's Live Link Face source)")
    p.add_argument("--subject", default=None, help="subject name of the packets sent (default: the input's)")
    p.add_argument("--record", type=Path, default=None, help="folder for the session's input and output takes")
    p.add_argument("--fade", type=float, default=0.5, help="seconds to cross-fade a style change (default 0.5)")
    p.add_argument("--reset-after", type=float, default=0.5,
                   help="a frame-time gap (seconds) that resets the GRU state (default 0.5)")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default 1)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: quit)")
    p.add_argument("--replay", type=Path, default=None, help="send this take as packets instead of relaying")
    p.add_argument("--speed", type=float, default=1.0, help="--replay speed (1 = the take's rate, 0 = flat out)")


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


def _replay(args: argparse.Namespace) -> int:
    from facts.export.live import clip_packets, parse_address, send_take
    from facts.toolkit.errors import FactsError
    from facts.toolkit.formats import read_clip

    if args.model or args.style:
        raise FactsError("--replay sends a take as Live Link Face packets; it takes no --model or --style")
    send = parse_address(args.send, "--send")
    clip = read_clip(args.replay)
    packets = clip_packets(clip, args.subject or args.replay.stem)
    print(f"sending {len(packets)} frames of {args.replay} at {clip.fps:g} fps"
          f"{f' x{args.speed:g}' if args.speed > 0 else ' (flat out)'} to {send[0]}:{send[1]}", file=sys.stderr)
    n = send_take(packets, send, clip.fps, args.speed)
    print(f"sent {n} packets to {send[0]}:{send[1]}")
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
    from facts.export.live import Recorder, Relay, open_socket, parse_address, serve
    from facts.export.transfer import parse_style
    from facts.toolkit.errors import FactsError

    if args.replay is not None:
        return _replay(args)
    if args.model is None or args.style is None:
        raise FactsError("facts live needs --model (a streaming export) and --style (or --replay TAKE)")
    listen = parse_address(args.listen, "--listen")
    send = parse_address(args.send, "--send")
    if args.fade < 0 or args.reset_after <= 0:
        raise FactsError("--fade must be 0 or more and --reset-after more than 0 seconds")
    gen = open_streaming(args.model, args.threads)
    status = _Status()
    recorder = Recorder(args.record) if args.record else None
    relay = Relay(gen, parse_style(args.style), parse_style(args.source, "--from") if args.source else None,
                  args.strength, subject=args.subject, fade=args.fade, reset_after=args.reset_after,
                  recorder=recorder, warn=status.message)
    sock = open_socket(listen)
    commands: queue.Queue[str] = queue.Queue()
    threading.Thread(target=_read_stdin, args=(commands,), daemon=True).start()
    status.message(f"relaying {listen[0]}:{listen[1]} -> {send[0]}:{send[1]} through {args.model} "
                   f"({relay.style_text()}); type 'quit' to stop")
    try:
        serve(relay, sock, send, duration=args.duration, commands=commands, on_reply=status.message,
              on_status=status)
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    status.message(relay.stats.line(last=None))
    if recorder is not None:
        paths = recorder.write()
        print(f"wrote {len(paths)} takes to {args.record}/")
    print(f"relayed {relay.stats.sent} of {relay.stats.received} packets")
    return 0
