"""The ``--init page`` picker on a camera (a fake one on a fake clock, frames let through by
the test): while it waits it shows the newest frames; the POSTed boxes must carry the token
(403), name a frame it still holds (409), be boxes (400) and come once (409); the run then
starts on the frame they were drawn on, and the frames shown before and after it are gap
rows, so every frame keeps its number."""

from __future__ import annotations

import json
import threading

import numpy as np
from steptrack.live.capture import Capture, CaptureConfig, LiveSource, Stamp
from steptrack.live.picker import BoxPicker, pick_boxes

from .live_clock import FakeCam, FakeClock, Gate


def post(picker: BoxPicker, **body: object) -> tuple[int, dict]:
    return picker.post("/boxes", json.dumps(body).encode())


def test_boxes_start_the_run_on_the_frame_they_were_drawn_on():
    clock, gate = FakeClock(), Gate()
    image = lambda k: np.full((64, 80, 3), k, np.uint8)  # noqa: E731 - frame k is all k
    cap = Capture("0", CaptureConfig(drop="none", reconnect=False), clock=clock,
                  opener=lambda s, t: FakeCam(clock, 60, gate=gate, image=image))  # fmt: skip
    picker = BoxPicker("0", 2, token="secret", clock=clock)
    cap.start()
    got: list = []
    worker = threading.Thread(target=lambda: got.append(pick_boxes(cap, picker)))
    worker.start()
    gate.let(40)
    with cap._cond:  # every frame let through is taken by the picker
        assert cap._cond.wait_for(lambda: cap.captured == 40 and not cap._queue, 30)
    shown = picker.jpeg_frame
    assert shown is not None and 29 <= shown <= 35  # twice a second: 64 fps, every 32nd
    assert sorted(picker.kept) == [0, shown]  # the first frame, then the newest
    assert picker.status()["picking"] and picker.status()["shown_frame"] == shown
    boxes = [[10, 10, 20, 20], [40, 30, 20, 20]]
    assert post(picker, frame=shown, boxes=boxes)[0] == 403  # no token
    assert post(picker, token="secreT", frame=shown, boxes=boxes)[0] == 403
    assert post(picker, token="secret", frame=shown - 1, boxes=boxes)[0] == 409  # not held
    code, answer = post(picker, token="secret", frame=shown, boxes=boxes[:1])
    assert code == 400 and "2 wanted" in answer["error"]
    assert post(picker, token="secret", frame=shown, boxes=[[1, 2]])[0] == 400
    assert post(picker, token="secret", frame=shown, boxes=boxes)[0] == 200
    assert post(picker, token="secret", frame=shown, boxes=boxes)[0] == 409  # once
    gate.let(20)  # the picker takes one more frame, sees the boxes, gives both back
    worker.join(30)
    ((stamp, frame, xywh),) = got
    assert stamp.index == shown and frame[0, 0, 0] == shown
    assert xywh.tolist() == boxes
    seen = list(LiveSource(cap))
    assert [i for i, _ in seen] == list(range(60))  # every number, in order
    tracked = [i for i, f in seen if f is not None]
    # the frames before it and those shown while it waited are gaps (the one in the
    # picker's hand when the boxes came, 39 or 40, is tracked after theirs)
    assert tracked[0] == shown and shown < tracked[1] <= 40
    assert tracked[1:] == list(range(tracked[1], 60))
    assert all(f[0, 0, 0] == i for i, f in seen if f is not None)


def test_boxes_the_check_refuses_are_drawn_again():
    """422 with the check's words; the picker still waits, the next boxes are taken."""
    clock = FakeClock()
    wrong = {(10, 10, 20, 20)}
    picker = BoxPicker("0", None, token="t", clock=clock,
                       check=lambda f, b: "box 0 holds no animal"
                       if {tuple(map(int, x)) for x in b} & wrong else None)  # fmt: skip
    picker.offer(Stamp(0, 0.0, 0.0), np.zeros((64, 80, 3), np.uint8))
    code, answer = post(picker, token="t", frame=0, boxes=[[10, 10, 20, 20]])
    assert (code, answer["error"]) == (422, "box 0 holds no animal")
    assert picker.picked is None and not picker.event.is_set()
    assert post(picker, token="t", frame=0, boxes=[[40, 30, 20, 20]])[0] == 200
    assert picker.event.is_set() and picker.picked[2].tolist() == [[40, 30, 20, 20]]
