"""``apest run``: the live daemon around the shared :class:`apest.engine.Engine`.

One thread does everything the replay does (receive, decode, tick, publish), on a
100 Hz monotonic schedule: each tick first reads what the socket holds (:mod:`.bus`)
into the inbox (:mod:`.inbox`), stamped with the kernel's receive time. Around that
loop: the bus link with fault handling (:mod:`.bus`), persistence of the learned
state (:mod:`.state`), systemd's notify protocol (:mod:`.notify`) and the operations
log (:mod:`.report`).
:mod:`.service` holds the :class:`~.service.Daemon` and the command line.
"""
