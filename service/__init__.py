"""pepper-pomdp: a multimodal, stratified POMDP dialogue manager for Pepper."""

__version__ = "0.1.0"
