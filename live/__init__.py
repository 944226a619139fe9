"""dany's application: OSC in/out, audio in, replay and the `dany` command line."""
