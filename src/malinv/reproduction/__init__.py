"""The 1977 report reproduced: its Appendix I listing, its Appendix II checks against
exact solutions, and its prediction curves (Figs. 6-28)."""
