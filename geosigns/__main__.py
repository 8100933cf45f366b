from geosigns.cli import main

# the guard matters: worker processes started with "spawn" (dask, --workers) import this module again
if __name__ == "__main__":
    main()
