from hexa_offboard.cli import main

raise SystemExit(main())
