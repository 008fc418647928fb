from rovernav.cli import main

raise SystemExit(main())
