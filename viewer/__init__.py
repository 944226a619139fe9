"""dany's viewer: moderngl rendering of the couple, in a window or offscreen."""
