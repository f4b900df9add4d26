"""The robot side of the NAOqi bridge: Pepper's events in, actions out (Python 2.7 and 3).

It speaks only the ``qi`` API, so the same code runs on the robot's own
Python 2.7 with the NAOqi 2.5 SDK and on a companion PC with the
Python 3 ``qi`` package. Nothing here imports ``qi`` at import time, nor
msgspec, structlog or zenoh.

Modules, one concern each:

- ``events``: pure conversion of NAOqi payloads to observation payloads;
- ``obsqueue``: the one queue that stamps and numbers observations;
- ``session``: the qi session, its fault detection, watchdog and reconnection;
- ``sensing``: ALMemory subscriptions;
- ``people``: who is there: the people tracked, the user leaving, their expressions;
- ``recognition``: ALSpeechRecognition: the vocabulary, and whether it listens;
- ``feedback``: the eye LEDs' answer to a phrase or a touch perceived;
- ``actions``: action commands to NAOqi calls (with ``_async=True``);
- ``link``: ``RobotLink``, the bus side's interface, and ``NaoqiLink``;
- ``wire``: the line protocol's lines: limits, ``LineReader``, ``encode_line``, ``decode_line``;
- ``lineproto``: the line protocol's client ``LineProtoLink``;
- ``server`` and ``__main__``: ``python -m bridge_naoqi.robot``;
- ``lineclient``: one client the server serves: its bounded reader and writer thread;
- ``config``: ``RobotConfig``, every setting with its default.

Observations
============

Each observation is ``{"modality": M, "payload": P}`` where ``P`` has
the fields of the matching ``schemas.messages`` type plus ``stamp``
(``time.time()`` on the robot side at reception) and ``seq`` (1, 2, ...
in arrival order, one counter for all modalities):

- distance: ``{"metres": 1.2, "sensor": "people"}`` (nearest person),
  ``{"band": "none", "sensor": "people"}`` (nobody there), or
  ``{"metres": 0.8, "sensor": "sonar"}``;
- emotion: ``{"scores": {"neutral": .., "happy": .., "surprised": ..,
  "angry": .., "sad": ..}, "person": 17}``;
- touch: ``{"part": "head"|"hand"|"bumper", "sensor": "Head/Touch/Middle"}``
  (presses only; see ``events`` for the rule that merges one pat seen
  twice);
- speech: ``{"text": "hello", "confidence": 0.62}``.

PROTOCOL
========

``python -m bridge_naoqi.robot --url tcp://127.0.0.1:9559 [--listen
HOST:PORT | --stdio] [--vocabulary hello,goodbye]`` (from the folder that
holds ``bridge_naoqi/``; where the package is installed, ``python -m
pepper_pomdp.bridge_naoqi.robot``) serves the robot over
newline-delimited JSON: one UTF-8 (in practice ASCII, non-ASCII escaped)
JSON object per line, ``\\n``-terminated, each with a ``type``. The
default listen address is ``127.0.0.1:9600`` (loopback only; give
``0.0.0.0:9600`` or the robot's address explicitly to reach it from the
network -- the protocol has no authentication, so prefer an ssh tunnel or
``--stdio`` through ssh). Port 0 picks a free port. In ``--listen`` mode
the first line on stdout is ``{"type": "listening", "host": H, "port": P}``.

Robot -> bus (the server sends ``hello``, ``state`` and ``asr`` to each new client):

- ``{"type": "hello", "protocol": 1, "url": "tcp://...", "max_line": 1048576,
  "idle_s": 60.0}`` -- ``max_line``: the longest line it reads (bytes, its
  newline aside); ``idle_s`` (TCP clients only): it drops a client that
  sends nothing for that long;
- ``{"type": "state", "state": "connected"|"disconnected", "reason": "..."}``
  -- the robot side's connection to NAOqi (sent on every change);
- ``{"type": "obs", "modality": "distance"|"emotion"|"touch"|"speech",
  "payload": {...}}`` -- as above, with ``stamp`` and ``seq``;
- ``{"type": "result", "id": "...", "status": "started"|"done"|"failed"|"rejected",
  "reason": "..."}`` -- the fate of a command; ``started`` then ``done`` or
  ``failed`` (reason: NAOqi's error text, "stopped", "preempted by <id>",
  "timeout after N s", "robot disconnected: ..."), or only ``rejected``
  (robot not connected, malformed command);
- ``{"type": "asr", "state": "listening"|"deaf"|"unknown", "reason": "...",
  "words": 3}`` -- the robot's speech recognition (sent on every change):
  ``deaf`` when the vocabulary is empty, when ALSpeechRecognition refuses it
  or the subscription (NAOqi's error as the reason), or while ALDialog
  (Autonomous Life's dialogue) holds the recogniser; ``unknown`` while the
  robot side is not connected to NAOqi; ``words``: the phrases of the
  vocabulary;
- ``{"type": "pong"}`` -- answer to ``ping``;
- ``{"type": "error", "reason": "..."}`` -- a line the server could not use
  (the client stays served), or why it closes the connection (the last line).

Bus -> robot:

- ``{"type": "cmd", "command": {"id": "c1", "robot": "r1", "turn": 3,
  "stratum": "dialogue", "action": "Greet", "say": "Hello!",
  "animation": "animations/Stand/Gestures/Hey_1", "posture": null,
  "timeout": 10.0}}`` -- an ``ActionCommand``; a command that comes while
  another runs pre-empts it;
- ``{"type": "stop"}`` -- interrupt the running command;
- ``{"type": "idle", "posture": "Stand"}`` -- stop, then go to the posture
  (the safe idle; only logged, no result);
- ``{"type": "vocabulary", "words": ["hello", "thank you"]}`` -- the phrases
  to listen for from now on, replacing ``--vocabulary`` (the bus side sends
  its vocabulary on every connection, replacing the one before);
  applied to ALSpeechRecognition at once and on every reconnection to
  NAOqi; anything but a list of strings gets an ``error`` line;
- ``{"type": "ping"}``; ``{"type": "ping", "role": "pc"}`` also claims the
  PC side (the bus side sends it first on every connection).

Observations that arrive while no client is connected are dropped. Unknown
fields are ignored; unknown ``type`` values get an ``error`` line.

Limits (settings, ``--set NAME=VALUE``):

- one PC side at a time: the first client to send ``cmd``, ``stop``,
  ``idle``, ``vocabulary`` or a ``ping`` with ``"role": "pc"`` is the PC side
  until it disconnects (one that vanished without closing, after
  ``line_idle_s``); another client that sends one of them gets an ``error``
  line and is closed. The other clients are watchers: they read, and may
  ``ping``. Besides the PC side, ``line_watchers`` (3) clients are served;
  while no PC side is connected, one more place is kept for it, and the
  connection that takes it must claim it with its first line within 5 s
  or is closed; a connection beyond those gets an ``error`` line and is
  closed at once;
- a line longer than ``line_max_bytes`` (1 MiB) gets an ``error`` line and
  its connection is closed; the robot side never holds more of it than
  that plus 64 KiB;
- a line that is not UTF-8 or not a JSON object, JSON nested deeper than 32
  or with more than 10,000 arrays and objects or 20,000 values (a parsed
  line costs a few times its size, not tens), a number of more than 100
  characters or beyond a double's range, NaN, Infinity, a command ``id`` of
  more than 200 characters or fields of the wrong kind get an ``error`` line
  and the client stays served (the robot side logs the first ten of each
  client, then counts them);
- a TCP client that sends nothing for ``line_idle_s`` (60 s; 0: never) gets
  an ``error`` line and is closed: send ``ping`` more often (the bus side
  does, every quarter of ``idle_s``);
- a client that leaves 1000 lines unread is dropped.
"""
