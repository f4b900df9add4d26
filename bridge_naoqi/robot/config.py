"""The robot side's settings: one plain object, every setting with a default.

``RobotConfig(**overrides)`` or ``RobotConfig.from_dict(mapping)`` (e.g. a
JSON file); unknown names are refused so a typo is an error, not a no-op.
"""

from .compat import integer_types, is_number, shorten, string_types

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Set, Tuple  # noqa: F401  # novm

# name -> (default, help). Times are in seconds.
DEFAULTS = [  # type: List[Tuple[str, Any, str]]
    ("url", "tcp://127.0.0.1:9559", "NAOqi address (NAOqi 2.5: tcp://HOST:9559; 2.9: tcps://HOST:9503)"),
    ("user", None, "NAOqi 2.9 login user (e.g. nao); None: no login, as NAOqi 2.5"),
    ("password", None, "NAOqi 2.9 login password (prefer the PEPPER_ROBOT_PASSWORD environment variable)"),
    ("connect_timeout_s", 3.0, "give up one connection attempt after this long"),
    ("reconnect_initial_s", 0.2, "first back-off delay after a lost or failed connection"),
    ("reconnect_max_s", 5.0, "back-off doubles up to this delay"),
    ("watchdog_period_s", 0.5, "how often the watchdog probes the robot (0 disables it)"),
    ("watchdog_timeout_s", 1.0, "a probe unanswered for this long means the robot hangs"),
    ("watchdog_key", "RobotConfig/Body/Type",
     "ALMemory key read by the probe when ALMemory has no ping(); any answer, even an error, counts"),
    ("people", True, "distance from PeoplePerception/PeopleDetected"),
    ("emotion", True, "expressions of the detected people (ExpressionProperties)"),
    ("max_tracked_people", 1, "watch the expressions of this many nearest people (1: the user)"),
    ("expression_poll_s", 0.2,
     "read the tracked people's ExpressionProperties this often (stored by insertData: no event)"),
    ("people_timeout_s", 3.0,
     "nobody detected for this long means the user left (0: only JustLeft / PeopleList / an empty PeopleDetected)"),
    ("memory_poll_s", 0.1, "read this often the keys whose ALMemory.subscriber() failed"),
    ("sonar", False, "distance from the front sonar (subscribes ALSonar)"),
    ("sonar_nothing_m", 5.0, "a sonar reading at or beyond this means nobody: band none (0: off)"),
    ("sonar_poll_s", 0.5, "read the sonar key this often when no event came for it (0: events only)"),
    ("touch", True, "touch events (head, hands)"),
    ("touch_merge_s", 0.5, "presses of one part closer than this are one touch"),
    ("vocabulary", [], "words or phrases for ALSpeechRecognition (empty: no speech)"),
    ("word_spotting", True, "ALSpeechRecognition word spotting"),
    ("asr_language", None, "ALSpeechRecognition.setLanguage, e.g. 'English' (None: leave as is)"),
    ("speech_min_confidence", 0.4, "ignore recognitions below this confidence"),
    ("asr_check_s", 2.0,
     "check this often that ALSpeechRecognition still listens for the vocabulary (ALDialog holding it, "
     "our subscription gone); 0: only when it is set up"),
    ("hear_feedback", "eyes",
     "show that a vocabulary phrase or a touch was perceived: 'eyes' (ALLeds.fadeRGB of hear_feedback_leds, "
     "then ALLeds.reset) or 'off'"),
    ("hear_feedback_leds", "FaceLeds", "the ALLeds group the feedback lights (FaceLeds: the eyes)"),
    ("hear_feedback_colour", "#00ff00",
     "the feedback's colour, '#rrggbb' or 0xRRGGBB (green: what Pepper's dialogue shows while it processes "
     "what it heard)"),
    ("hear_feedback_s", 0.6, "how long the feedback colour stays before the eyes go back to their default"),
    ("hear_feedback_fade_s", 0.05, "fade time of ALLeds.fadeRGB into the feedback colour"),
    ("hear_feedback_while_acting", False,
     "also give the feedback while a command is carried out (Pepper's dialogue does not listen while it speaks, "
     "so it shows none then)"),
    ("subscriber_name", "PepperPomdpBridge", "name used to subscribe ASR, sonar and extractors"),
    ("subscribe_extractors", True, "subscribe ALPeoplePerception and ALFaceCharacteristics"),
    ("animated_speech", False, "always speak with ALAnimatedSpeech (otherwise only for ^ markers)"),
    ("posture_speed", 0.5, "speed fraction for ALRobotPosture.goToPosture"),
    ("motion_actions", {"wake_up": "wakeUp", "wakeUp": "wakeUp", "rest": "rest", "Rest": "rest"},
     "action names that call ALMotion.wakeUp / ALMotion.rest"),
    ("stop_grace_s", 0.5, "after a stop, wait this long for the stopped calls to end"),
    ("queue_size", 1000, "observations kept while nobody reads them (oldest dropped)"),
    ("line_max_bytes", 1 << 20,
     "a line longer than this (bytes, its newline aside) is refused with an error line and its client dropped"),
    ("line_watchers", 3,
     "clients served besides the PC side (the one client that sends cmd, stop, idle or vocabulary); "
     "a connection beyond that is refused with an error line"),
    ("line_idle_s", 60.0,
     "a TCP client that sends nothing for this long is dropped (the PC side pings well before); 0: never"),
]

_NAMES = [entry[0] for entry in DEFAULTS]
FEEDBACK_MODES = ("eyes", "off")
MAX_PHRASES = 1000  # ALSpeechRecognition's vocabularies are tens of phrases
MAX_PHRASE = 200


def check_vocabulary(words, allow_text=True):
    # type: (Any, bool) -> List[Any]
    """``words`` as a list of phrases: a list of strings, or (``allow_text``) one comma-separated string.

    Blank phrases are dropped and duplicates kept once (in order); anything
    else than strings, more than ``MAX_PHRASES`` phrases or a phrase longer
    than ``MAX_PHRASE`` characters is refused with a ValueError naming it.
    """
    if allow_text and isinstance(words, string_types):
        words = words.split(",")
    if not isinstance(words, (list, tuple)):
        raise ValueError("a vocabulary is a list of phrases, got %s %s"
                         % (type(words).__name__, shorten(repr(words), 80)))
    phrases = []  # type: List[Any]
    seen = set()  # type: Set[Any]
    for word in words:
        if not isinstance(word, string_types):
            raise ValueError("a vocabulary phrase must be a string, got %s %s"
                             % (type(word).__name__, shorten(repr(word), 80)))
        word = word.strip()
        if len(word) > MAX_PHRASE:
            raise ValueError("a vocabulary phrase of more than %d characters: %s"
                             % (MAX_PHRASE, shorten(word, 80)))
        if word and word not in seen:
            seen.add(word)
            phrases.append(word)
            if len(phrases) > MAX_PHRASES:
                raise ValueError("a vocabulary of more than %d phrases" % MAX_PHRASES)
    return phrases


def colour_code(value):
    # type: (Any) -> int
    """A colour as ALLeds.fadeRGB takes it (``0x00RRGGBB``) from ``"#rrggbb"``, ``"0xrrggbb"`` or an int."""
    if is_number(value) and int(value) == value:
        code = int(value)
    elif isinstance(value, string_types):
        digits = value.strip().lower()
        for prefix in ("#", "0x"):
            if digits.startswith(prefix):
                digits = digits[len(prefix):]
        try:
            code = int(digits, 16) if len(digits) == 6 else -1
        except ValueError:
            code = -1
    else:
        code = -1
    if not 0 <= code <= 0xFFFFFF:
        raise ValueError("a colour is '#rrggbb' or a number from 0 to 0xFFFFFF, got %r" % (value,))
    return code


class RobotConfig(object):
    """All settings of the robot side; see ``DEFAULTS`` for names, defaults and meaning."""

    def __init__(self, **overrides):
        # type: (**Any) -> None
        for name, default, _help in DEFAULTS:
            if isinstance(default, (list, dict)):
                default = type(default)(default)
            setattr(self, name, default)
        self.update(overrides)

    def __getattr__(self, name):
        # type: (str) -> Any
        # Only for names no setting has (every setting is set in __init__); tells mypy the rest are Any.
        raise AttributeError("no robot setting %r (known: %s)" % (name, ", ".join(_NAMES)))

    @classmethod
    def from_dict(cls, mapping):
        # type: (Dict[str, Any]) -> RobotConfig
        return cls(**dict(mapping))

    def update(self, mapping):
        # type: (Dict[str, Any]) -> RobotConfig
        unknown = sorted(set(mapping) - set(_NAMES))
        if unknown:
            raise ValueError("unknown robot setting(s): %s (known: %s)"
                             % (", ".join(unknown), ", ".join(_NAMES)))
        for name, value in mapping.items():
            setattr(self, name, value)
        self.validate()
        return self

    def validate(self):
        # type: () -> None
        if not isinstance(self.url, string_types) or "://" not in self.url:
            raise ValueError("url must look like tcp://HOST:9559, got %r" % (self.url,))
        for name in ("connect_timeout_s", "reconnect_initial_s", "reconnect_max_s",
                     "watchdog_timeout_s", "posture_speed", "expression_poll_s", "memory_poll_s"):
            if not float(getattr(self, name)) > 0:
                raise ValueError("%s must be > 0" % name)
        for name in ("watchdog_period_s", "sonar_poll_s", "touch_merge_s", "stop_grace_s",
                     "speech_min_confidence", "people_timeout_s", "asr_check_s", "hear_feedback_s",
                     "hear_feedback_fade_s"):
            if float(getattr(self, name)) < 0:
                raise ValueError("%s must be >= 0" % name)
        for name, least in (("line_max_bytes", 256), ("line_watchers", 0)):
            value = getattr(self, name)
            if not isinstance(value, integer_types) or isinstance(value, bool) or value < least:
                raise ValueError("%s must be a whole number >= %d, got %r" % (name, least, value))
        if not is_number(self.line_idle_s) or self.line_idle_s < 0:
            raise ValueError("line_idle_s must be a number >= 0, got %r" % (self.line_idle_s,))
        vocabulary = self.__dict__["vocabulary"]  # type: Any
        if isinstance(vocabulary, string_types):
            vocabulary = [w.strip() for w in vocabulary.split(",") if w.strip()]
        self.vocabulary = check_vocabulary(vocabulary)
        if self.hear_feedback not in FEEDBACK_MODES:
            raise ValueError("hear_feedback must be one of %s, got %r"
                             % (", ".join(FEEDBACK_MODES), self.hear_feedback))
        if not isinstance(self.hear_feedback_leds, string_types) or not self.hear_feedback_leds.strip():
            raise ValueError("hear_feedback_leds must name an ALLeds group such as FaceLeds, got %r"
                             % (self.hear_feedback_leds,))
        colour = self.__dict__["hear_feedback_colour"]  # type: Any
        self.hear_feedback_colour = colour_code(colour)

    def as_dict(self):
        # type: () -> Dict[str, Any]
        return {name: getattr(self, name) for name in _NAMES}

    def __repr__(self):
        # type: () -> str
        def shown(name):
            value = getattr(self, name)
            return "***" if name == "password" and value else repr(value)
        return "RobotConfig(%s)" % ", ".join("%s=%s" % (n, shown(n)) for n in _NAMES)
