"""A tiny RTSP server for the live tests: gst-rtsp-server (Debian's python3-gi and
gir1.2-gst-rtsp-server-1.0) serving a video file as lossless H.264 on 127.0.0.1.

Run with the system Python that has ``gi``: ``/usr/bin/python3 tests/rtsp_server.py /abs/VIDEO
PORT`` -> ``rtsp://127.0.0.1:PORT/live`` (each client gets the clip from its first frame).
"""

import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

video, port = sys.argv[1], sys.argv[2]
Gst.init(None)
server = GstRtspServer.RTSPServer()
server.set_address("127.0.0.1")
server.set_service(port)
factory = GstRtspServer.RTSPMediaFactory()
factory.set_launch(
    f"( uridecodebin uri=file://{video} ! videoconvert ! video/x-raw,format=I420"
    " ! x264enc pass=quant quantizer=0 speed-preset=ultrafast tune=zerolatency key-int-max=10"
    " ! rtph264pay name=pay0 pt=96 config-interval=1 )"
)
server.get_mount_points().add_factory("/live", factory)
server.attach(None)
print(f"rtsp://127.0.0.1:{port}/live", flush=True)
GLib.MainLoop().run()
