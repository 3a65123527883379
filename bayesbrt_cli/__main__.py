from bayesbrt_cli.cli import main

main()
