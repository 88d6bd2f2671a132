"""The acquisition phase (Sec. 4.4, Appendix B): objects start on a table; grasp policies, trained from
pre-grasp annotations while a script lifts the hand base, acquire them; then the interaction policy
takes over (``two_stage.py``)."""
