from dm1.deploy.export import main

raise SystemExit(main())
