"""accelgw gateway: composition of fdir, drivers and dbc; daemon and CLI."""
