"""``python -m tubeplan`` and the ``tubeplan`` command."""
import signal


def _end_by_the_signal():
    """End the process by SIGINT, as the default action does (a shell reports status 130)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.raise_signal(signal.SIGINT)


def run():
    """Import the command line and run it.

    Until the command line has been imported, a Ctrl-C ends the process by the signal, as a shell
    reports it (status 130), instead of a traceback from inside an import; then the command line
    handles it. A Ctrl-C that the parent process ignores stays ignored.
    """
    try:
        held = signal.getsignal(signal.SIGINT) is signal.default_int_handler
        if held:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
    except KeyboardInterrupt:  # it came before the switch
        _end_by_the_signal()
    from tubeplan.cli.commands import main

    if held:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    main()


if __name__ == "__main__":
    run()
