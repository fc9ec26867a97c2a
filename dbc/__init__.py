"""accelgw dbc: the gateway's CAN database and its cantools codec."""
