"""What a run leaves behind and how it is watched: a team's messages as Foxglove channels.

A :class:`~rgx.recording.recorder.Recorder` is fed the team's messages (decoded, with
their keys) and logs them on Foxglove channels, stamped with simulated time. The channels
go to every sink of the recorder's :class:`foxglove.Context`: an MCAP file
(:func:`~rgx.recording.live.open_recording`), a Foxglove WebSocket server
(:func:`~rgx.recording.live.start_live_view`), or both at once. The live team, ``rgx view``
and the benchmark feed the same recorder, so a recording looks the same whichever made it.

The map's bytes grow with what changed, not with the map: a 200 x 200 m map at 0.1 m is
20 MB as one grid, and about 1 kB per changed tile. In Foxglove's 3D panel, show
``/map/tiles`` and ``/regions/tiles`` (and hide the keyframes) for the live picture.

Every channel is in the frame ``map``; message timestamps and MCAP log times are the
simulated time (seconds since the simulator started, as nanoseconds).

A recording is read back with :class:`~rgx.recording.reader.RecordingReader` (``rgx
render`` and ``rgx export-ros`` do): its channels, robots, time span and run metadata when
opened, then its messages, decoded when asked for; also one cut short by a killed writer.

=====================  =====================  ==============================================
channel                schema                 what
=====================  =====================  ==============================================
``/map/tiles``         foxglove.SceneUpdate   the team's map (the merged map with every
                                              robot's own map added) as the 64 x 64-cell
                                              tiles that changed, one entity per tile
                                              (``map-tile-<row>-<col>``: a triangle list
                                              per cell state), over ``map-base``
``/regions/tiles``     foxglove.SceneUpdate   each robot's current ROI in the robot's
                                              colour, as the tiles that changed
``/map``               foxglove.Grid          keyframes of the whole map (the first, one
                                              when a viewer subscribes, the last, and a
                                              few between): fields ``red``, ``green``,
                                              ``blue``, ``alpha`` (its colours) and
                                              ``occupancy`` (int8: -1, 0, 100)
``/regions``           foxglove.Grid          keyframes of the regions; ``robot`` field:
                                              the robot's index + 1, 0 for none
``/subtasks``          foxglove.SceneUpdate   per robot: ROI outline and guide path
``/goals``             foxglove.SceneUpdate   per robot: navigation path and goal
``/robots/<r>/pose``   foxglove.PoseInFrame   the robot's pose
``/robots/<r>/path``   foxglove.PosesInFrame  its trajectory so far
``/log``               foxglove.Log           the center's log (plans, triggers, failures)
                                              and the team's own events
``/stats``             JSON                   explored area and share, robot states
=====================  =====================  ==============================================

The modules: ``channels`` (topics, colours, grid and outline messages), ``recorder``,
``live`` (MCAP files, the live view), ``reader``, ``render`` (plan, map and overlap
pictures), ``video`` (a recording drawn as frames), ``encode`` (frames as GIF or MP4
files) and ``rosbag`` (rosbag2 export).

May import: rgx.recording, rgx.transport, rgx.protocol, rgx.algo, rgx.fileio.
"""
