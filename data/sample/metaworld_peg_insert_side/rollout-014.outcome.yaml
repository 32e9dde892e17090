policy_id: scripted-chunked-noise1.0-lapse0.02
round: 0
success: false
t_max_s: 6.25
task: insert the peg into the hole from the side
termination: failure
verified: true
