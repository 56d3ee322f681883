"""Training stages 4 and 5 on synthetic signals with known answers (issue 4): object states and
transition midpoints, hand transition intervals, and the evaluation's interval matching."""
from __future__ import annotations

import numpy as np

from hoconv_plugins.capture_ingest import evaluate, intervals, states

FPS = 30.0


def _minjerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


# -- stage 4: rigid motion states ---------------------------------------------------------------
def test_onset_finds_the_knee_of_a_minimum_jerk_move():
    t = np.arange(40.0)
    d = 0.002 + 0.08 * _minjerk((t - 12.3) / 21.5)
    t0, rms = states.onset(d[:30])
    assert abs(t0 - 12.3) <= 0.05 and rms < 1e-4
    t0, _ = states.onset(d[:30] + np.random.default_rng(0).normal(0, 0.0005, 30))
    assert abs(t0 - 12.3) <= 1.0


def _lift(T=150, t0=40.3, t1=100.6, dur=24.0, height=0.10, noise=0.0007, seed=3):
    """Poses of an object lifted from rest at t0 and put back down, at rest again from t1."""
    t = np.arange(T, dtype=float)
    h = height * (_minjerk((t - t0) / dur) - _minjerk((t - (t1 - dur)) / dur))
    P = np.tile(np.eye(4), (T, 1, 1))
    P[:, :3, 3] = [0.1, 0.2, 0.6]
    P[:, 1, 3] += h
    P[:, :3, 3] += np.random.default_rng(seed).normal(0, noise, (T, 3))
    return P


def test_motion_states_midpoints_at_the_motion_onset_and_end():
    P = _lift()
    seg = states.motion_segment(P, np.arange(len(P)), FPS)
    tr = seg["transitions"]
    assert [(x["from"], x["to"]) for x in tr] == [("still", "moving"), ("moving", "still")]
    # the truth convention: halfway between the last still and the first moving frame
    assert abs(tr[0]["midpoint"] - 40.5) <= 1.0
    assert abs(tr[1]["midpoint"] - 100.5) <= 1.0
    assert seg["labels"][60] == 1 and seg["labels"][10] == 0 and seg["labels"][-1] == 0


def test_motion_states_slow_move_knee_is_exact_without_noise():
    P = _lift(T=400, t1=350, dur=90.0, noise=0.0)       # a 3 s move: the coarse labels lag by ~15 frames
    tr = states.motion_segment(P, np.arange(len(P)), FPS)["transitions"]
    assert [round(x["midpoint"], 1) for x in tr] == [40.3, 350.0]


def test_motion_states_ignore_jitter_and_a_new_resting_place():
    P = _lift()
    P[115:130, :3, 3] += [0.009, 0.0, 0.0]            # a registration glitch after the put-down
    seg = states.motion_segment(P, np.arange(len(P)), FPS)
    assert [(x["from"], x["to"]) for x in seg["transitions"]] == [("still", "moving"), ("moving", "still")]
    Q = _lift()
    Q[90:, 2, 3] += 0.05 * _minjerk((np.arange(90, len(Q)) - 90) / 10.0)   # carried 5 cm away, put down there
    seg = states.motion_segment(Q, np.arange(len(Q)), FPS)
    assert [(x["from"], x["to"]) for x in seg["transitions"]] == [("still", "moving"), ("moving", "still")]
    assert seg["labels"][-1] == 0


def test_motion_states_are_deterministic():
    P = _lift()
    a = states.motion_segment(P, np.arange(len(P)), FPS)
    b = states.motion_segment(P.copy(), np.arange(len(P)), FPS)
    assert a["transitions"] == b["transitions"] and np.array_equal(a["labels"], b["labels"])


# -- stage 4: articulation states -----------------------------------------------------------------
def test_segment_ignores_single_frame_registration_failures():
    sig = np.r_[np.zeros(30), _minjerk(np.arange(1, 13) / 12.0), np.ones(40), 1 - _minjerk(np.arange(1, 13) / 12.0),
                np.zeros(30)]
    sig = sig + np.random.default_rng(0).normal(0, 0.02, len(sig))
    sig[15] = 1.0            # one frame registered in the other state
    sig[70] = 0.0
    D = np.abs(sig[:, None] - sig[None, :])
    seg = states.segment(sig, {"in": 0.0, "out": 1.0}, D, np.arange(len(sig)), FPS)
    tr = seg["transitions"]
    assert [(t["from"], t["to"]) for t in tr] == [("in", "out"), ("out", "in")]
    # the half-way crossings of the noise-free signal: 30 + 5.5 and 30 + 12 + 40 + 5.5
    assert abs(tr[0]["midpoint"] - 35.5) <= 1.0 and abs(tr[1]["midpoint"] - 87.5) <= 1.0


def test_a_registration_failure_inside_a_transition_does_not_move_its_midpoint():
    # a display flipping open in 8 frames, one frame mid-way registered closed (the phone's frame
    # 46): the midpoint is the clean crossing's; the 5-frame median the states use would put it a
    # frame late
    ramp = _minjerk(np.arange(1, 9) / 8.0)
    clean = np.r_[np.zeros(30), ramp, np.ones(40)]
    sig = clean.copy()
    sig[30 + 5] = 0.0
    D = np.abs(clean[:, None] - clean[None, :])
    want = states.segment(clean, {"closed": 0.0, "open": 1.0}, D, np.arange(len(sig)), FPS)["transitions"][0]
    got = states.segment(sig, {"closed": 0.0, "open": 1.0}, D, np.arange(len(sig)), FPS)["transitions"][0]
    assert abs(want["midpoint"] - 33.0) < 1e-9          # ramp frame 33 is minjerk(0.5) = 0.5
    assert abs(got["midpoint"] - want["midpoint"]) < 1e-9
    from scipy.ndimage import median_filter
    med = median_filter(sig, size=5, mode="nearest")
    k = int(np.flatnonzero(med >= 0.5)[0])
    assert k - 1 + (0.5 - med[k - 1]) / (med[k] - med[k - 1]) > want["midpoint"] + 0.7
    # a glitch that reads half-way three frames before the crossing is not it (the first frame
    # over half-way, unconfirmed, would be: 30.0)
    sig = clean.copy()
    sig[30] = 1.0
    assert abs(states.segment(sig, {"closed": 0.0, "open": 1.0}, D, np.arange(len(sig)), FPS)
               ["transitions"][0]["midpoint"] - want["midpoint"]) < 1e-9


# -- stage 5: hand intervals ----------------------------------------------------------------------
def test_rapid_intervals_are_exact_on_ramps_without_smoothing():
    x = np.zeros(100)
    x[30:41] = np.linspace(0, 1, 11)
    x[41:] = 1.0
    x[70:76] = np.linspace(1, 0.4, 6)
    x[76:] = 0.4
    runs, v = intervals.rapid_intervals(x, smooth=0)
    assert runs == [(30, 40), (70, 75)]


def test_two_movements_one_after_the_other_are_two_intervals():
    # two presses one right after the other (the speed dips to a third of the peaks between them,
    # never below the run's edge level): two intervals, cut at the dip
    T = 90
    t = np.arange(T, dtype=float)
    x = 0.6 * _minjerk((t - 20) / 12) + 0.6 * _minjerk((t - 31) / 12)
    runs, v = intervals.rapid_intervals(x, smooth=1.5)
    assert runs == [(21, 31), (32, 42)]
    assert v[31] == v[25:38].min() and v[31] < 0.5 * v.max()    # the first ends at the dip
    # without the split: one run over both
    one, _ = intervals.rapid_intervals(x, smooth=1.5, valley=0)
    assert one == [(21, 42)]
    # a shallow dip (a move that only slows down) is one movement
    y = 0.6 * _minjerk((t - 20) / 12) + 0.45 * _minjerk((t - 27) / 12)
    assert len(intervals.rapid_intervals(y, smooth=1.5)[0]) == 1


def test_split_at_valleys_deepest_first_and_no_short_piece():
    v = np.array([0, 1, 3, 5, 3, 1, 0.5, 1, 4, 6, 4, 1, 0.8, 3, 0.9, 0], float)
    assert intervals.split_at_valleys(v, 1, 14) == [(1, 6), (7, 14)]   # 0.8 sits in a 3-frame tail
    assert intervals.split_at_valleys(v, 1, 14, min_len=2) == [(1, 6), (7, 12), (13, 14)]
    assert intervals.split_at_valleys(v, 1, 14, valley=0.05) == [(1, 14)]


def test_transition_intervals_known_offsets():
    T = 160
    t = np.arange(T, dtype=float)
    ang = np.zeros((T, 20))
    ang[:, 6] = 0.8 * (_minjerk((t - 30) / 12) - _minjerk((t - 60) / 12))        # flex 30..42, extend 60..72
    ang[:, 10] = 0.5 * (_minjerk((t - 110) / 12) - _minjerk((t - 130) / 12))      # second transition
    ang += np.random.default_rng(1).normal(0, 1e-4, ang.shape)
    hs, proj, comps, mean, var = intervals.transition_intervals(ang, [50.0, 125.0], FPS)
    assert [len(h) for h in hs] == [2, 2]
    # the intervals cover the motions (a minimum-jerk move: speed above 10 % of its peak over
    # ~83 % of its duration, the Gaussian smoothing widens that by about a frame on each side)
    exp = [[(30, 42), (60, 72)], [(110, 122), (130, 142)]]
    for k, m in enumerate([50.0, 125.0]):
        for h, (a, b) in zip(hs[k], exp[k]):
            assert abs(h["start_frame"] - a) <= 1 and abs(h["end_frame"] - b) <= 1
            assert abs(h["start"] - (h["start_frame"] - m) / FPS) < 1e-6
            assert h["key_poses"][0] == 0 and h["key_poses"][-1] == h["end_frame"] - h["start_frame"]
    # the same signal shifted by 7 frames: the same offsets relative to the shifted midpoints
    hs2, *_ = intervals.transition_intervals(np.roll(ang, 7, axis=0), [57.0, 132.0], FPS)
    assert [[(h["start"], h["end"]) for h in x] for x in hs2] == [[(h["start"], h["end"]) for h in x] for x in hs]


def test_hand_intervals_stay_with_their_transition():
    x = np.zeros(120)
    x[40:51] = np.linspace(0, 1, 11)
    x[51:] = 1.0
    x[62:73] = np.linspace(1, 0, 11)
    x[73:] = 0.0
    # transitions at 45 and 80: the halfway point 62.5 splits the two motions
    hs = intervals.hand_intervals(x, [45.0, 80.0], FPS)
    assert [(h["start_frame"], h["end_frame"]) for h in hs[0]] == [(38, 52)] or \
        all(h["end_frame"] <= 62 for h in hs[0])
    assert all(h["start_frame"] >= 63 for h in hs[1]) and len(hs[1]) == 1


def test_a_tracked_hand_s_creep_does_not_stretch_its_intervals():
    # the same two movements, clean and with what a tracker adds: a slow creep (hidden fingers
    # following the key poses' interpolation, 16 % of the peak speed) and jitter; the resting level
    # of speed that creep gives is subtracted, and the intervals agree with the clean ones within
    # two frames, where without it they stretch into the movements' tails
    T = 200
    t = np.arange(T, dtype=float)
    P = np.zeros((T, 3))
    P[:, 0] = _minjerk((t - 40) / 20) - 0.7 * _minjerk((t - 120) / 25)
    P[:, 1] = 0.4 * _minjerk((t - 120) / 25)
    clean, _ = intervals.rapid_intervals(P)
    assert clean == [(43, 57), (123, 142)]
    Q = P.copy()
    Q[:, 2] = 0.015 * t
    Q += np.random.default_rng(5).normal(0, 0.003, Q.shape)
    got, v = intervals.rapid_intervals(Q)
    assert len(got) == 2
    for (a, b), (c, d) in zip(clean, got):
        assert abs(a - c) <= 2 and abs(b - d) <= 2
    raw, _ = intervals.rapid_intervals(Q, rest=0)
    assert raw[1][0] <= 120 and raw[1][1] >= 147


def test_a_movement_that_only_grazes_a_transition_window_is_not_its_interval():
    t = np.arange(200, dtype=float)
    reach = _minjerk((t - 40) / 11)                  # within 1.5 s (45 frames) of the midpoint at 60
    # a movement from frame 100 to 130 enters the window (it ends at 105) but peaks outside it
    x = reach - _minjerk((t - 100) / 30)
    hs = intervals.hand_intervals(x, [60.0], FPS)[0]
    assert len(hs) == 1 and hs[0]["start_frame"] >= 39 and hs[0]["end_frame"] <= 52
    # the same movement 15 frames earlier peaks inside: clipped to the window, it is kept
    y = reach - _minjerk((t - 85) / 30)
    hs = intervals.hand_intervals(y, [60.0], FPS)[0]
    assert len(hs) == 2 and hs[1]["end_frame"] == 105


# -- evaluation -----------------------------------------------------------------------------------
def test_match_intervals_is_one_to_one_by_overlap():
    truth = [{"start": -1.0, "end": -0.6}, {"start": -0.3, "end": 0.3}]
    est = [{"start": -0.35, "end": 0.2}, {"start": -0.95, "end": -0.5}, {"start": 0.8, "end": 1.0}]
    pairs = evaluate.match_intervals(truth, est)
    assert pairs == [(truth[0], est[1]), (truth[1], est[0])]
    assert evaluate.match_intervals(truth, []) == []


def test_hand_interval_times_use_the_frame_numbers():
    x = np.zeros(60)
    x[20:31] = np.linspace(0, 1, 11)
    x[31:] = 1.0
    frames = np.r_[np.arange(10), np.arange(12, 62)]       # frames 10 and 11 were skipped
    hs = intervals.hand_intervals(x, [35.0], FPS, frames=frames)[0]
    h0 = intervals.hand_intervals(x, [35.0], FPS)[0]
    assert [(h["start_frame"], h["end_frame"]) for h in hs] == [(h["start_frame"], h["end_frame"]) for h in h0]
    # rows 20.. are frames 22..: relative to the same midpoint row the offsets are equal
    assert [(h["start"], h["end"]) for h in hs] == [(h["start"], h["end"]) for h in h0]
    hs = intervals.hand_intervals(x, [5.0], FPS, frames=frames, window=10.0)[0]
    assert abs(hs[0]["start"] - (frames[hs[0]["start_frame"]] - 5.0) / FPS) < 1e-6


def test_replay_window_keeps_the_reach_before_a_grasp_and_not_jitter():
    """The stored hand transition runs back over the wrist's reach towards the object (a pause
    before the fingers close bridged), but a hand that holds still with tracking jitter adds
    nothing."""
    fps = 30.0
    P = np.zeros((100, 3))
    P[:20, 0] = 0.2
    P[20:40, 0] = np.linspace(0.2, 0.0, 20)      # the reach: 0.3 m/s
    hints = [[{"start_frame": 45, "end_frame": 55}]]  # the fingers close after a 5-frame pause
    (lo, hi), = intervals.replay_windows(P, hints, [50.0], fps)
    assert 17 <= lo <= 22 and hi == 55
    jitter = np.random.default_rng(0).normal(0, 0.001, (100, 3))
    assert intervals.replay_windows(jitter, hints, [50.0], fps) == [(45, 55)]
    # within the interval window (1.5 s = 45 frames around the midpoint)
    (lo, _), = intervals.replay_windows(P, hints, [80.0], fps)
    assert lo == 35  # the reach is cut where the window opens (frame 35)
