"""The model and policy a service configuration names: loaded, or trained once and cached."""

from __future__ import annotations

import os
from pathlib import Path

import structlog

from pepper_pomdp import __version__
from pepper_pomdp.config import ServiceConfig
from pepper_pomdp.dialogue.evidence import check_against_model
from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.io.policy_file import load_policy, save_policy
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.pomdp.solvers import default_policy

__all__ = ["load_brain", "policy_cache_path"]

log = structlog.get_logger("pepper_pomdp.service")


def policy_cache_path(model: Model) -> Path:
    """Where a policy trained at start for ``model`` is kept: the user's cache directory."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pepper-pomdp" / "policies" / f"{model.content_hash()[:32]}-qlearning-seed0-{__version__}.json"


def load_brain(config: ServiceConfig) -> tuple[Model, Policy]:
    """The model and policy the configuration names.

    With no policy file, Q-learning (seed 0) is trained at the first start and
    cached by the model's content hash, so later starts load it in milliseconds.
    """
    model = load_model(config.model)
    for note in model.notes:
        log.info("model loaded with rescaled rows", note=note)
    check_against_model(config, model)
    if config.policy:
        return model, load_policy(config.policy, model)
    cached = policy_cache_path(model)
    if cached.is_file():
        try:
            return model, load_policy(cached, model)
        except PepperPomdpError as exc:
            log.warning("cached policy unusable; training again", path=str(cached), error=str(exc))
    log.info("no policy file: training Q-learning with seed 0", cache=str(cached))
    policy = default_policy(model)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        save_policy(policy, cached)  # atomic: a concurrent start reads the old file or the whole new one
    except (OSError, PepperPomdpError) as exc:  # a read-only home, a full disk: serve all the same
        log.info("policy not cached", path=str(cached), error=str(exc))
    return model, policy
