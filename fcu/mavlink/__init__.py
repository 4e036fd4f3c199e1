"""MAVLink 2 on the vehicle side: the link, its handler table, and the protocol services."""
