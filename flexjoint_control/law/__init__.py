"""The control laws: signals, U_r of (5), the passivity-based law (4)-(5), the rigid baseline."""
