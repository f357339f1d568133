from rd_jax.cli import main

raise SystemExit(main())
