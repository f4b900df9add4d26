# Each active stratum's belief, the action chosen and its value, for one turn:
# pepper/{robot}/state/belief as a ROS 2 message.
std_msgs/Header header

string robot                            # the robot's id on the service's bus
uint32 turn                             # the dialogue turn
StratumBelief[] strata                  # every stratum's belief
string action                           # the action chosen ("" for none)
string acting_stratum                   # the stratum that chose it ("" for none)
float64 value                           # its value (NaN when none)
string command_id                       # the command sent for it ("" for none)
diagnostic_msgs/KeyValue[] evidence     # the turn's evidence: modality -> label (or JSON of scores)
