from daemon.security.cli import main

main()
