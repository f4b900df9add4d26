# What became of a command: the robot bridge's report on pepper/{robot}/evt/action.
std_msgs/Header header

string STARTED="started"
string DONE="done"
string FAILED="failed"
string REJECTED="rejected"

string id           # the command's id
string status       # one of the four above
string reason       # why it failed or was rejected ("" otherwise)
string action       # the command's action, when the bridge says it ("" otherwise)
