"""The paper's published numbers (Tables I–IV of Zhang et al.), for side-by-side comparison.

Splits are ordered both_seen, both_unseen, unseen_scenes, unseen_objects as in the paper.
"""

SPLIT_ORDER = ("both_seen", "both_unseen", "unseen_scenes", "unseen_objects")

# Table I: SR and SPL (%), keyed by (teacher present, method)
TABLE1 = {
    (False, "baseline"): {"sr": (35.2, 11.9, 18.6, 13.0), "spl": (24.1, 7.7, 9.1, 6.9)},
    (False, "feedback"): {"sr": (4.8, 0.0, 1.3, 0.3), "spl": (1.1, 0.0, 0.4, 0.1)},
    (False, "semi25"): {"sr": (40.6, 7.9, 23.1, 13.3), "spl": (26.8, 4.5, 11.6, 8.5)},
    (False, "semi75"): {"sr": (33.9, 6.7, 18.1, 18.5), "spl": (27.4, 6.7, 11.4, 16.3)},
    (True, "feedback"): {"sr": (70.9, 26.3, 71.4, 37.0), "spl": (46.4, 17.2, 39.7, 24.2)},
    (True, "semi25"): {"sr": (51.6, 6.6, 35.7, 15.1), "spl": (34.1, 4.1, 20.2, 8.3)},
    (True, "semi75"): {"sr": (72.1, 8.6, 50.1, 24.8), "spl": (50.9, 4.6, 34.0, 18.9)},
}

# Table II: average change in uncertainty by navigation / Ask actions
TABLE2 = {
    (False, "baseline"): {"nav": (13.8, 2.43, 6.9, 6.8), "ask": None},
    (False, "semi25"): {"nav": (15.8, 8.8, 8.1, 26.1), "ask": None},
    (False, "semi75"): {"nav": (19.5, 17.8, 13.8, 17.2), "ask": None},
    (True, "feedback"): {"nav": (15.6, 14.2, 6.7, 17.3), "ask": (22.2, 26.4, 7.6, 21.9)},
    (True, "semi25"): {"nav": (20.1, 6.9, 6.4, 29.4), "ask": (23.6, 30.8, 15.6, 10.5)},
    (True, "semi75"): {"nav": (19.4, 7.0, 11.6, 11.0), "ask": (28.3, 19.9, 21.2, 13.6)},
}

# Table III: ask statistics (%), teacher present
TABLE3 = {
    "feedback": {"ask": (34.9, 24.6, 42.1, 37.4), "consecutive": (0.3, 0.4, 0.2, 0.4),
                 "vapid": (57.8, 70.8, 70.4, 63.3), "insignificant": (80.3, 81.2, 94.2, 73.8)},
    "semi25": {"ask": (15.6, 13.5, 17.1, 12.2), "consecutive": (14.3, 11.8, 16.1, 5.8),
               "vapid": (86.0, 88.2, 78.3, 86.2), "insignificant": (93.6, 86.3, 96.0, 80.0)},
    "semi75": {"ask": (23.1, 16.2, 19.3, 25.8), "consecutive": (5.4, 5.1, 5.5, 5.6),
               "vapid": (75.4, 70.1, 73.4, 64.6), "insignificant": (78.9, 83.4, 94.3, 87.9)},
}

# Table IV: feedback variations, teacher present: SR and SPL (%)
TABLE4 = {
    "binary": {"sr": (32.8, 22.4, 23.7, 18.4), "spl": (22.3, 6.1, 9.9, 6.3)},
    "noisy": {"sr": (58.8, 18.2, 59.0, 20.0), "spl": (36.1, 10.5, 33.0, 12.2)},
    "language": {"sr": (74.3, 42.6, 63.2, 51.8), "spl": (43.5, 23.0, 28.9, 29.8)},
    "feedback": {"sr": (70.9, 26.3, 71.4, 37.0), "spl": (46.4, 17.2, 39.7, 24.2)},
}
