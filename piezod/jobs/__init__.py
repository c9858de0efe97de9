"""Jobs: what a user submits, their queue and their persistence."""
