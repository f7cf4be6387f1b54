"""Method B (thesis Sec. 3.2): the contrastive objectives, their agent, and zero-shot inference of a reward's z."""
