"""Rerun recordings of twin runs, one idea per module.

==========  ==========================================================================
catalog     what is logged where: the entity paths, their units and labels, the timelines
blueprint   the default viewer layout, built from what a recording holds
recorder    :class:`~twin.io.rerun.recorder.Recorder`, which streams a run to a file and/or
            a live viewer
viewer      the live targets: a display, a listening URL, a spawned native viewer
decimate    the min/max envelope that ``--record-rate`` keeps of long scalar series
readback    reading a recording back (scalar series, rows per entity, blueprint views)
repair      ``rerun rrd verify``, and a valid file from a killed run's temporary one
            (``python -m twin.io.rerun repair FILE``)
==========  ==========================================================================
"""
