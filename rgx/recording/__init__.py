"""What a run leaves behind and how it is watched: Foxglove channels, MCAP recordings,
the live view and reading recordings back (``record``), plan and map pictures
(``render``), GIF and MP4 videos (``video``) and rosbag2 export (``rosbag``).

May import: rgx.recording, rgx.transport, rgx.protocol, rgx.algo, rgx.fileio.
"""
