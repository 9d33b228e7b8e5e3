"""The navigate stage: the vehicle's position through each test mission's long outages, aided by each method."""
