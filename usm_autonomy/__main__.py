from usm_autonomy.cli.main import main

raise SystemExit(main())
