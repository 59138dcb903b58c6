"""``python -m hallnb`` runs the command line."""

from hallnb.face.cli import main

raise SystemExit(main())
