"""Autonomous exploration (thesis chapter 13, section 14.4): incremental frontiers, Weiszfeld
goal candidates, the eq. (14.11) goal selection, the figure-14.10 state machine, its node and
the strategy comparison of section 14.5.3."""
