"""Fleets: many vehicles' logs replayed into one table of every wheel's estimate.

- :mod:`apest.fleet.discover`: which files are logs, and whose;
- :mod:`apest.fleet.run`: each vehicle's logs replayed in time order, in parallel;
- :mod:`apest.fleet.table`: the rows, the flags, the drifts, CSV and Parquet.
"""
