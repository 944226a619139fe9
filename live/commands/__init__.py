"""One module per `dany` subcommand: configure(parser) and run(args)."""
