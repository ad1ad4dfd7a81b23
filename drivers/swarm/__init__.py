"""The swarm SITL: one plant process for N vehicles with the acoustic channel between them
(:mod:`drivers.swarm.sim`), N pilots each its own MAVLink system with the formation on top
(:mod:`drivers.swarm.pilot`), one ground-station endpoint for them all
(:mod:`drivers.swarm.router`), the scripted run (:mod:`drivers.swarm.run`) and the replay
of a vehicle's record (:mod:`drivers.swarm.replay`)."""
