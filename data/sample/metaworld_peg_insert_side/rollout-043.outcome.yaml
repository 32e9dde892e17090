policy_id: scripted-chunked-noise0.6-lapse0.01
round: 1
success: true
t_max_s: 6.25
task: insert the peg into the hole from the side
termination: success
verified: true
