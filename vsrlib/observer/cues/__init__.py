"""The depth cues: focus (Section 2.3) and its lens-law calibration (6.1), vergence
(2.2), and stereo matching (2.1)."""
