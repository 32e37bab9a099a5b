"""Step 3 of Section 5: local surface estimation (the focus-grid seeds, seeded stereo on
the parallel pair, and the filter that decides which stereo points are merged)."""
