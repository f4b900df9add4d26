"""The shipped model where asking pays: the solver's policy asks when unsure and beats QMDP and Q-learning."""

from __future__ import annotations

import numpy as np

from pepper_pomdp.pomdp.io.model_file import load_model
from pepper_pomdp.pomdp.simulate import evaluate
from pepper_pomdp.pomdp.solvers import QMDP, PointBased, QLearning


def test_asking_pays_for_the_solver_and_never_for_the_mdp_policies() -> None:
    dialogue = load_model("asking").stratum("dialogue")
    ask = dialogue.action_index("Ask")
    solved = PointBased(time_limit=20, max_trials=40).solve(dialogue)
    qmdp = QMDP().solve(dialogue)
    learnt = QLearning(episodes=300).solve(dialogue)
    flat = dialogue.b0
    assert solved.choose(flat)[0] == ask
    sure = np.array([0.02, 0.92, 0.02, 0.02, 0.02])
    assert dialogue.actions[solved.choose(sure)[0]] == "Cheer"
    for policy in (qmdp, learnt):  # asking changes no state, so an MDP policy sees no use in it
        assert policy.choose(flat)[0] != ask
    results = [evaluate(dialogue, p, episodes=600, horizon=60, seed=2) for p in (solved, qmdp, learnt)]
    best, *others = results
    for other in others:
        assert best.mean - best.ci95 > other.mean + other.ci95
