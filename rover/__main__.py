from rover.cli import main

raise SystemExit(main())
