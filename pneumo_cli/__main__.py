from pneumo_cli.cli.app import main

main()
