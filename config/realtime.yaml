# Real-time process settings for the 1 kHz loop (docs/NODES.md, "Process settings"): SCHED_FIFO
# (the executor's thread one above the others), the controller on a core of its own, memory
# locked. Off in the other files.
# Add this file to each process of the loop:
#   ros2 run flexbalance sim --ros-args --params-file config/realtime.yaml [other files]
#   ros2 run flexbalance controller --ros-args --params-file config/realtime.yaml
# The process needs CAP_SYS_NICE or RLIMIT_RTPRIO >= 80 and RLIMIT_MEMLOCK (ulimit -r / -l),
# and a second CPU; where it lacks one the node exits with code 2 and says which setting.
controller:
  ros__parameters:
    realtime:
      priority: 80
      cpu_affinity: [1]
      lock_memory: true
plant:
  ros__parameters:
    realtime:
      priority: 80
      cpu_affinity: [0]
      lock_memory: true
metrics:
  ros__parameters:
    realtime:
      priority: 80
      cpu_affinity: [0]
      lock_memory: true
