"""Dense goal candidates near lane centerlines, with goal and lane labels (`dtnt sample-goals`)."""
