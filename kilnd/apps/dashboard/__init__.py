"""``kilnd dashboard``: a live web page of the bus (the kiln strip, trends, drive, alarms, loop
health, signal quality), served by the Python standard library's HTTP server with Server-Sent
Events.

Modules: :mod:`.trends` (bounded, decimated ring buffers), :mod:`.state` (the model the bus
fills: latest values, alarms, status objects), :mod:`.history` (recordings into the trends),
:mod:`.bridge` (the Zenoh session: subscriptions and the alarm acknowledge query), :mod:`.hub`
(per-browser bounded queues), :mod:`.web` (the request handler), :mod:`.server` (the command).
"""
