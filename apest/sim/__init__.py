"""A truck simulator that writes CAN logs in the contract's layout plus the ground truth.

The pieces, one concept per module:

- :mod:`apest.sim.vehicle`: longitudinal dynamics, thesis eq. 22-30;
- :mod:`apest.sim.brakes`: chamber pressure lag and the brake force of eq. 8, linearised;
- :mod:`apest.sim.tyres`: each wheel's speed from slip, tyre radius and turning (ch. 2.1.3);
- :mod:`apest.sim.road`: hills and the biased RoadSlope signal (ch. 7.3.2);
- :mod:`apest.sim.driver`: the drive cycle and the test modes of ch. 2.2;
- :mod:`apest.sim.measurement`: noise, resolution and the floor truncation of ch. 6.5;
- :mod:`apest.sim.frames`: packing signals into the DBC's frames;
- :mod:`apest.sim.loop`: the 100 Hz loop tying them together;
- :mod:`apest.sim.truth`: the ground-truth JSON;
- :mod:`apest.sim.output`: the log and truth files (``apest simulate``).

Everything but :mod:`apest.sim.output` is pure: the same scenario and seed give the
same arrays, and so the same log bytes.
"""
