"""``vehicle-estimation bench``: speed against filterpy, Gymnasium and dynamax."""
