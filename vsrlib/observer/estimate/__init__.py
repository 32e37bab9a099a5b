"""Step 3 of Section 5: local surface estimation (the focus-grid seeds, seeded stereo on
the parallel pair or the rectified verged pair, each point's uncertainty, the filter that
decides which stereo points are merged, what of them the home origin sees, and the joint
criterion of Section 4.2.2)."""
