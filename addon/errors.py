"""The add-on's one error type: operators catch it and report its message, naming the photo or point."""


class EpipoleError(Exception):
    """A problem with the artist's input (a missing photo file, a name clash, ...).

    The message is shown as is in Blender's report (``self.report({'ERROR'}, str(error))``):
    it names the photo or point concerned and says what to do.
    """
