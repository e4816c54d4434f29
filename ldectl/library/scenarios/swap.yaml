spec_version: 1
name: swap
description: "Hard because the drones are each other's obstacles: the swarm starts on its formation and every drone flies to the slot across the centre, so the two halves pass through each other (and past a drone that holds the centre)."
spawn: {layout: formation}
slot_assignment: opposite
obstacles: []
