# One action for the robot to carry out, chosen by the dialogue service for one
# turn: what the service publishes on pepper/{robot}/cmd/action, as a ROS 2 message.
std_msgs/Header header

string id           # the command's id; the results of the command carry it
string robot        # the robot's id on the service's bus
uint32 turn         # the dialogue turn that chose it
string stratum      # the stratum that chose it, e.g. "distance" or "dialogue"
string action       # the action's name, e.g. "Greet"
string say          # what the robot says ("" for nothing)
string animation    # an animation to play ("" for none)
string posture      # a posture to take ("" for none)
float64 timeout     # seconds the service waits for a result (0: its own default)
