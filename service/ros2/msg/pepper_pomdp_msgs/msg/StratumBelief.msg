# One stratum of the dialogue POMDP after a turn: its belief over its states.
string name                 # the stratum, e.g. "dialogue"
string[] states             # its states, in the model's order
float64[] probabilities     # the belief: one probability per state, same order
bool active                 # whether the stratum is in play
bool updated                # whether this turn's evidence updated it
string action               # the action it chose this turn ("" for none)
float64 value               # that action's value (NaN when it chose none)
bool impossible             # the evidence was impossible under the model (belief reset)
string runner_up            # its next best action ("" when none)
float64 runner_up_value     # and that action's value (NaN when none)
