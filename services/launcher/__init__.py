"""``apfnav run``: one scenario end to end in separate processes."""
