"""Policy files: JSON for Q tables, APPL/SARSOP's XML format for alpha vectors.

**Q tables** (QMDP, Q-learning) are JSON: ``format``, the model's content
hash, the solver's name and settings, and per stratum its state and action
names and Q.

**Alpha vectors** are written in the XML format of APPL/SARSOP's
``pomdpsol`` (read by its ``pomdpsim``/``pomdpeval`` and by py-pomdp)::

    <Policy version="0.1" type="value" model="..." ...>
      <AlphaVector vectorLength="S" numObsValue="1" numVectors="K">
        <Vector action="a" obsValue="0">v_1 ... v_S</Vector>
        ...

with extra attributes on ``Policy`` that those tools ignore: ``modelHash``,
``stratum``, ``states`` and ``actions`` (JSON lists of names), ``solver``,
``settings`` (JSON) and the bounds at b0, ``lowerBound``/``upperBound``. A
stratified model's policy is one file whose root ``<Policies>`` holds one
such ``<Policy>`` per stratum. A file from SARSOP itself has none of the
extra attributes: it is accepted for a single-stratum model when its vector
length and actions fit (it cannot be checked by names, which it does not carry).

Reading matches the policy to the model by names: states and actions are
reordered to the model's order, and a stratum, state or action the model
does not have is refused, as is a policy made for another model.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import BinaryIO

import msgspec
import numpy as np

from pepper_pomdp.errors import PolicyError
from pepper_pomdp.pomdp.io.limits import MAX_TABLE_NUMBERS
from pepper_pomdp.pomdp.model import Model, Stratum
from pepper_pomdp.pomdp.policy import AlphaVectorPolicy, Policy, QTablePolicy, StratumPolicy

__all__ = ["POLICY_FORMAT", "load_policy", "save_policy"]

POLICY_FORMAT = "pepper-pomdp-policy/1"
#: A policy file larger than this is refused unless the caller lifts the cap.
MAX_POLICY_BYTES = 512 * 1024 * 1024


class _StratumFile(msgspec.Struct, forbid_unknown_fields=True):
    stratum: str
    states: list[str]
    actions: list[str]
    #: Decoded once its size is known to fit (``_read_json``).
    Q: msgspec.Raw


class _PolicyFile(msgspec.Struct, forbid_unknown_fields=True):
    format: str
    model_hash: str
    method: str
    strata: list[_StratumFile]
    settings: dict[str, float | int | str] = msgspec.field(default_factory=dict)


# --- writing ------------------------------------------------------------------


def save_policy(policy: Policy, path: str | os.PathLike[str]) -> None:
    """Write ``policy``: XML when every stratum has alpha vectors, JSON when every one has a Q table."""
    kinds = {type(p) for p in policy.strata.values()}
    if kinds == {QTablePolicy}:
        data = _json_bytes(policy)
    elif kinds == {AlphaVectorPolicy}:
        data = _xml_bytes(policy)
    else:
        raise PolicyError("a policy file holds Q tables or alpha vectors, not both")
    # Atomic: written beside the target, then renamed over it, so that a reader (or a
    # write that fails half-way, on a full disk) never leaves a policy cut short.
    target = Path(path)
    partial = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        partial.write_bytes(data)
        os.replace(partial, target)
    except OSError as exc:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)
        raise PolicyError(f"{path}: cannot write the policy: {exc.strerror}") from None


def _json_bytes(policy: Policy) -> bytes:
    strata = []
    for p in policy.strata.values():
        assert isinstance(p, QTablePolicy)
        strata.append(
            _StratumFile(
                stratum=p.stratum,
                states=list(p.states),
                actions=list(p.actions),
                Q=msgspec.Raw(msgspec.json.encode(p.Q.tolist())),
            )
        )
    doc = _PolicyFile(
        format=POLICY_FORMAT,
        model_hash=policy.model_hash,
        method=policy.method,
        settings=policy.settings,
        strata=strata,
    )
    return msgspec.json.format(msgspec.json.encode(doc)) + b"\n"


def _policy_element(policy: Policy, p: AlphaVectorPolicy, source: str) -> ET.Element:
    root = ET.Element(
        "Policy",
        {
            "version": "0.1",
            "type": "value",
            "model": source,
            "modelHash": policy.model_hash,
            "stratum": p.stratum,
            "states": json.dumps(list(p.states)),
            "actions": json.dumps(list(p.actions)),
            "solver": policy.method,
            "settings": json.dumps(policy.settings),
            "lowerBound": repr(float(p.lower)),
            "upperBound": repr(float(p.upper)),  # np.float64 would write its repr
        },
    )
    vectors = ET.SubElement(
        root,
        "AlphaVector",
        {
            "vectorLength": str(len(p.states)),
            "numObsValue": "1",
            "numVectors": str(len(p.vectors)),
        },
    )
    for action, row in zip(p.vector_actions.tolist(), p.vectors, strict=True):
        element = ET.SubElement(vectors, "Vector", {"action": str(action), "obsValue": "0"})
        element.text = " ".join(repr(float(x)) for x in row)
    return root


def _xml_bytes(policy: Policy) -> bytes:
    elements = [
        _policy_element(policy, p, policy.model_source)
        for p in policy.strata.values()
        if isinstance(p, AlphaVectorPolicy)
    ]
    bounds = "; ".join(
        f"{p.stratum}: value at b0 in [{p.lower:.6g}, {p.upper:.6g}]"
        for p in policy.strata.values()
        if isinstance(p, AlphaVectorPolicy)
    )
    if len(elements) == 1:
        root = elements[0]
    else:
        root = ET.Element("Policies", {"modelHash": policy.model_hash, "solver": policy.method})
        root.extend(elements)
    ET.indent(root, space="")
    body = ET.tostring(root, encoding="unicode")
    comment = f"{policy.method} policy; {bounds}".replace("--", "- -")  # "--" may not appear in a comment
    return (f'<?xml version="1.0" encoding="ISO-8859-1"?>\n<!-- {comment} -->\n{body}\n').encode(
        "latin-1", errors="xmlcharrefreplace"
    )


# --- reading ------------------------------------------------------------------


def load_policy(
    path: str | os.PathLike[str],
    model: Model,
    *,
    max_bytes: int = MAX_POLICY_BYTES,
    max_numbers: int = MAX_TABLE_NUMBERS,
) -> Policy:
    """Read a policy file (JSON or SARSOP XML) and match it to ``model`` by names and content hash.

    A policy of more than ``max_numbers`` numbers (alpha vectors x states, or a Q table's
    states x actions) is refused as soon as that shows, before it is held.
    """
    try:
        size = Path(path).stat().st_size
        if size > max_bytes:
            raise PolicyError(f"{path}: {size} bytes, larger than the {max_bytes}-byte cap for a policy file")
        with open(path, "rb") as f:
            head = f.read(4096)
            if head.lstrip().startswith(b"<"):
                f.seek(0)
                return _read_xml(f, str(path), model, max_numbers)
            data = head + f.read(max_bytes + 1 - len(head))
    except OSError as exc:
        raise PolicyError(f"{path}: cannot read the policy file: {exc.strerror}") from None
    if not data.strip():
        raise PolicyError(f"{path}: the policy file is empty")
    return _read_json(data, str(path), model, max_numbers)


def _over(numbers: int, what: str, where: str, cap: int) -> PolicyError:
    return PolicyError(
        f"{where}: {what} would hold {numbers} numbers, over the cap of {cap} "
        "(--max-table-size lifts it, if the machine has the memory)"
    )


def _check_hash(found: str, model: Model, where: str) -> None:
    expected = model.content_hash()
    if found != expected:
        raise PolicyError(
            f"{where}: trained for another model (policy's model {found[:19]}…, "
            f"{model.source} is {expected[:19]}…); make one for this model with `pepper-pomdp train` or `pepper-pomdp solve`"
        )


def _stratum_of(model: Model, name: str, where: str) -> Stratum:
    try:
        return model.stratum(name)
    except KeyError:
        raise PolicyError(
            f"{where}: stratum {name!r} is not in the model (strata: {', '.join(s.name for s in model.strata)})"
        ) from None


def _complete(strata: dict[str, StratumPolicy], model: Model, where: str) -> None:
    missing = [s.name for s in model.strata if s.name not in strata]
    if missing:
        raise PolicyError(f"{where}: no policy for stratum {missing[0]!r}")


#: The most bytes one number of a Q table takes in a policy file (digits, comma, indentation).
_BYTES_PER_NUMBER = 64


def _read_json(data: bytes, where: str, model: Model, max_numbers: int = MAX_TABLE_NUMBERS) -> Policy:
    try:
        doc = msgspec.json.decode(data, type=_PolicyFile)
    except msgspec.DecodeError as exc:
        raise PolicyError(f"{where}: not a policy file: {exc}") from None
    for entry in doc.strata:
        numbers = len(entry.states) * len(entry.actions)
        if numbers > max_numbers:
            raise _over(numbers, f"stratum {entry.stratum!r}'s Q table", where, max_numbers)
        if len(entry.Q) > _BYTES_PER_NUMBER * numbers + 1024:
            raise PolicyError(
                f"{where}: stratum {entry.stratum!r}: Q must be finite, {len(entry.states)} rows of "
                f"{len(entry.actions)} numbers"
            )
    if doc.format != POLICY_FORMAT:
        raise PolicyError(f"{where}: format {doc.format!r}, expected {POLICY_FORMAT!r}")
    _check_hash(doc.model_hash, model, where)
    strata: dict[str, StratumPolicy] = {}
    for entry in doc.strata:
        stratum = _stratum_of(model, entry.stratum, where)
        here = f"{where}: stratum {entry.stratum!r}"
        try:
            rows = msgspec.json.decode(entry.Q, type=list[list[float]])
        except msgspec.DecodeError as exc:
            raise PolicyError(f"{here}: not a policy file: {exc}") from None
        Q = np.array(rows, dtype=np.float64)
        if Q.shape != (len(entry.states), len(entry.actions)) or not np.isfinite(Q).all():
            raise PolicyError(f"{here}: Q must be finite, {len(entry.states)} rows of {len(entry.actions)} numbers")
        policy = QTablePolicy(entry.stratum, tuple(entry.states), tuple(entry.actions), Q)
        strata[entry.stratum] = policy.matched(stratum, here)
    _complete(strata, model, where)
    return Policy(model_hash=doc.model_hash, method=doc.method, strata=strata, settings=doc.settings)


def _names(element: _Element, key: str, where: str) -> tuple[str, ...] | None:
    text = element.get(key)
    if text is None:
        return None
    try:
        names = json.loads(text)
    except ValueError:
        names = None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise PolicyError(f"{where}: attribute {key!r} must be a JSON list of names")
    return tuple(names)


class _Element:
    """What the reader keeps of a ``<Policy>``: its attributes and its vectors, not its XML."""

    def __init__(self, attrib: dict[str, str]) -> None:
        self.attrib = attrib
        self.vectors: AlphaVectorPolicy | None = None
        self.problem = ""  # why its vectors cannot be read, said once the stratum is known

    def get(self, key: str, default: str | None = None) -> str | None:
        return self.attrib.get(key, default)


def _read_xml(f: BinaryIO, where: str, model: Model, max_numbers: int = MAX_TABLE_NUMBERS) -> Policy:
    """The policy of an XML file, read element by element: what it holds is checked as it comes."""
    root: _Element | None = None
    elements: list[_Element] = []
    current: _Element | None = None
    reader: _Vectors | None = None
    try:
        for event, element in ET.iterparse(f, events=("start", "end")):
            if root is None:
                if element.tag not in ("Policy", "Policies"):
                    raise PolicyError(f"{where}: root element <{element.tag}>, expected <Policy> or <Policies>")
                root = _Element(dict(element.attrib))
            if event == "start":
                if element.tag == "Policy" and current is None:
                    current = _Element(dict(element.attrib))
                elif element.tag == "AlphaVector" and current is not None and reader is None:
                    reader = _Vectors(element.attrib, current, where, max_numbers)
            elif element.tag == "Vector" and reader is not None:
                reader.add(element)
                element.clear()
            elif element.tag == "AlphaVector" and reader is not None:
                reader.finish()
                reader = None
            elif element.tag == "Policy" and current is not None:
                elements.append(current)
                current = None
                element.clear()
    except ET.ParseError as exc:
        raise PolicyError(f"{where}: not a policy file: {exc}") from None
    if root is None or not elements:
        raise PolicyError(f"{where}: no <Policy> element")
    model_hash = root.get("modelHash") or elements[0].get("modelHash")
    if model_hash is not None:
        _check_hash(model_hash, model, where)
    strata: dict[str, StratumPolicy] = {}
    settings: dict[str, float | int | str] = {}
    for element in elements:
        name = element.get("stratum")
        if name is None:
            if len(model.strata) != 1 or len(elements) != 1:
                raise PolicyError(
                    f"{where}: a <Policy> without a stratum name, for a model of {len(model.strata)} strata"
                )
            name = model.top.name
        stratum = _stratum_of(model, name, where)
        here = f"{where}: stratum {name!r}"
        if element.problem or element.vectors is None:
            raise PolicyError(f"{here}: {element.problem or 'no <AlphaVector> element'}")
        policy = element.vectors
        states = _names(element, "states", here) or stratum.states
        actions = _names(element, "actions", here) or stratum.actions
        if policy.vectors.shape[1] != len(states):
            raise PolicyError(f"{here}: vectors of length {policy.vectors.shape[1]}, for {len(states)} states")
        if policy.vector_actions.max(initial=0) >= len(actions):
            raise PolicyError(
                f"{here}: a vector's action {int(policy.vector_actions.max())} is out of range 0..{len(actions) - 1}"
            )
        policy = AlphaVectorPolicy(
            name,
            states,
            actions,
            policy.vectors,
            policy.vector_actions,
            _float(element.get("lowerBound")),
            _float(element.get("upperBound")),
        )
        strata[name] = policy.matched(stratum, here)
        try:
            settings = json.loads(element.get("settings") or "{}")
        except ValueError:
            settings = {}
    _complete(strata, model, where)
    method = root.get("solver") or elements[0].get("solver") or "alpha-vectors"
    return Policy(model_hash=model_hash or model.content_hash(), method=method, strata=strata, settings=settings)


def _float(text: str | None) -> float:
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


class _Vectors:
    """The ``<Vector>`` rows of one ``<AlphaVector>``, counted against the cap as they come."""

    def __init__(self, attrib: dict[str, str], policy: _Element, where: str, cap: int) -> None:
        self.policy, self.where, self.cap = policy, where, cap
        self.rows: list[np.ndarray] = []
        self.actions: list[int] = []
        self.length = -1
        try:
            self.length = int(attrib.get("vectorLength", ""))
        except ValueError:
            policy.problem = "<AlphaVector> needs an integer vectorLength"
            return
        if attrib.get("numObsValue", "1") != "1":
            policy.problem = (
                f"numObsValue {attrib.get('numObsValue')} (factored, fully observed variables) is not supported; only 1"
            )
            return
        try:
            declared = int(attrib.get("numVectors", "0"))
        except ValueError:
            declared = 0
        if declared * max(self.length, 1) > cap:  # what the file says it holds, before reading it
            raise _over(declared * self.length, f"{declared} alpha vectors of {self.length} states", where, cap)

    def add(self, vector: ET.Element) -> None:
        if self.policy.problem:
            return
        k = len(self.rows)
        if (k + 1) * max(self.length, 1) > self.cap:
            raise _over(
                (k + 1) * self.length, f"more than {k} alpha vectors of {self.length} states", self.where, self.cap
            )
        try:
            action = int(vector.get("action", ""))
            values = np.array((vector.text or "").split(), dtype=np.float64)
        except ValueError:
            self.policy.problem = f"vector {k}: needs an integer action and numbers"
            return
        if values.shape != (self.length,) or not np.isfinite(values).all() or action < 0:
            self.policy.problem = f"vector {k}: expected {self.length} finite numbers and an action >= 0"
            return
        self.rows.append(values)
        self.actions.append(action)

    def finish(self) -> None:
        if self.policy.problem:
            return
        if not self.rows:
            self.policy.problem = "no <Vector> in <AlphaVector>"
            return
        self.policy.vectors = AlphaVectorPolicy(
            "", (), (), np.vstack(self.rows), np.array(self.actions, dtype=np.int64)
        )
