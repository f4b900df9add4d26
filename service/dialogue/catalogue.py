"""The catalogue a service gives its robots' bridges: its vocabulary, its model's intents, its actions.

Made once at start from the configuration and the model; the service serves
it on ``pepper/{robot}/cfg/catalogue`` (see ``pepper_pomdp.app``).
"""

from __future__ import annotations

import msgspec

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.model import Model
from pepper_pomdp.schemas.catalogue import Catalogue, make_catalogue

from .settings import DialogueSettings

__all__ = ["catalogue_of", "speech_intents"]


def speech_intents(settings: DialogueSettings, model: Model) -> list[str]:
    """The values of the model's speech modality (every stratum that has it), in the model's order."""
    modality = settings.observations.speech.modality
    values: dict[str, None] = {}
    for stratum in model.strata:
        spec = stratum.modalities.get(modality)
        if spec is not None:
            values.update(dict.fromkeys(spec.values))
    return list(values)


def catalogue_of(settings: DialogueSettings, model: Model) -> Catalogue:
    """The catalogue of these settings for this model; ConfigError when it is over a bound of ``Catalogue``
    (phrases, actions), naming the configuration."""
    catalogue = make_catalogue(
        settings.observations.speech.vocabulary, speech_intents(settings, model), settings.actions
    )
    try:  # what the bridges' decoder will check, refused here at start rather than there
        msgspec.convert(msgspec.to_builtins(catalogue), Catalogue)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{settings.source}: the catalogue served to the bridges: {exc}") from None
    return catalogue
