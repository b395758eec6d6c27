from usm_autonomy.cli.main import main

if __name__ == "__main__":  # guard: spawned worker processes re-import the main module
    raise SystemExit(main())
