"""The NAOqi bridge: Pepper's sensor events to bus observations, bus action commands to NAOqi calls.

``bridge_naoqi.robot`` is the robot side (Python 2.7 and 3, speaks only
the ``qi`` API); ``bridge_naoqi.virtual`` is a virtual Pepper for tests
and demos. This package file stays importable on Python 2.7 and imports
nothing (in particular not ``qi``).
"""
