"""Step 2 of Section 5: exploratory fixation (aim, focus both cameras, detect occlusion
when focus and vergence disagree, register the centres by NCC)."""
