from amr_ray.cli import main

raise SystemExit(main())
