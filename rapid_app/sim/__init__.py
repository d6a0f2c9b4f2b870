"""Newton simulation: static scene collision shapes now; quadrotor fleets later."""
