cmake_minimum_required(VERSION 3.8)
project(pepper_pomdp_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(diagnostic_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ActionCommand.msg"
  "msg/ActionResult.msg"
  "msg/StratumBelief.msg"
  "msg/BeliefSnapshot.msg"
  DEPENDENCIES std_msgs diagnostic_msgs
)

ament_package()
