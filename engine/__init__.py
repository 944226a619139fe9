"""dany's engine: the model and everything offline. Imports nothing from live/ or viewer/."""
