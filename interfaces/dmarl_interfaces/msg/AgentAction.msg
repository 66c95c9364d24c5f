# The action agent <agent_id> chose for simulator step <step> (Eq. 6 order:
# 0 up, 1 up-right, 2 right, 3 down-right, 4 down, 5 down-left, 6 left, 7 up-left, 8 stay, 9 comm).
std_msgs/Header header
uint32 step
uint8 agent_id
uint8 action
