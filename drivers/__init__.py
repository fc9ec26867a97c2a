"""accelgw drivers: channel sources, scale-factor stores and simulated devices (no fdir)."""
