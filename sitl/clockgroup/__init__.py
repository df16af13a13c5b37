"""One simulated time for several SITL processes: a coordinator (`sitl clock-group`) and its
members (`sitl --clock-group HOST:PORT`). See `coordinator` for the protocol and the rules."""
