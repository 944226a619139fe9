"""Music: the 419-d feature layout, offline and streaming extraction, beat grids for takes without music."""
