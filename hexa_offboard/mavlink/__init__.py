"""MAVLink for the offboard service: connection strings and asyncio transports (connection),
the receive path with its counters (receiver), telemetry -> VehicleState and commands -> packets
(codec), and the .tlog writer (tlog). Wire conventions: world NED, body FRD, MAVLink 2."""
