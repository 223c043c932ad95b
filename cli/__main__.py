from balbot.cli.main import main

raise SystemExit(main())
