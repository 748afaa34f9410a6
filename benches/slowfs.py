"""A slow disk for the fault suite: a passthrough FUSE filesystem over a directory whose writes
run at a set bandwidth, with a set latency per write (an SD card, a busy network share). The
writing process really blocks in write(2), in the kernel, as on a slow device; reads and
metadata are passed through at full speed. Writes are served one at a time, as by one disk.

    .venv/bin/python benches/slowfs.py BACKING MOUNTPOINT --bandwidth 20000 --latency 0.005

Runs in the foreground until unmounted (`umount MOUNTPOINT`) or killed. Needs root (or FUSE
permissions), /dev/fuse and libfuse2 (scripts/setup.sh installs it; fusepy is in
requirements.txt). On start it prints `mounted` once the mount point answers.
"""
import argparse
import errno
import os
import threading
import time

from fuse import FUSE, FuseOSError, Operations


class SlowWrites(Operations):
    """Passthrough to `root`; each write takes `latency + len(data) / bandwidth` seconds."""

    def __init__(self, root: str, bandwidth: float, latency: float):
        self.root, self.bandwidth, self.latency = root, bandwidth, latency
        self.disk = threading.Lock()  # one write at a time, as one device
        self.written = 0

    def _path(self, path: str) -> str:
        return os.path.join(self.root, path.lstrip('/'))

    def __call__(self, op, *args):
        try:
            return super().__call__(op, *args)
        except OSError as e:
            raise FuseOSError(e.errno or errno.EIO) from e

    def access(self, path, mode):
        if not os.access(self._path(path), mode):
            raise FuseOSError(errno.EACCES)

    def getattr(self, path, fh=None):
        st = os.lstat(self._path(path))
        return {k: getattr(st, k) for k in ('st_atime', 'st_ctime', 'st_gid', 'st_mode',
                                             'st_mtime', 'st_nlink', 'st_size', 'st_uid')}

    def readdir(self, path, fh):
        return ['.', '..', *os.listdir(self._path(path))]

    def statfs(self, path):
        st = os.statvfs(self._path(path))
        return {k: getattr(st, k) for k in ('f_bavail', 'f_bfree', 'f_blocks', 'f_bsize',
                                             'f_favail', 'f_ffree', 'f_files', 'f_flag',
                                             'f_frsize', 'f_namemax')}

    def chmod(self, path, mode):
        os.chmod(self._path(path), mode)

    def chown(self, path, uid, gid):
        os.chown(self._path(path), uid, gid)

    def utimens(self, path, times=None):
        os.utime(self._path(path), times)

    def mkdir(self, path, mode):
        os.mkdir(self._path(path), mode)

    def rmdir(self, path):
        os.rmdir(self._path(path))

    def unlink(self, path):
        os.unlink(self._path(path))

    def rename(self, old, new):
        os.rename(self._path(old), self._path(new))

    def create(self, path, mode, fi=None):
        return os.open(self._path(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)

    def open(self, path, flags):
        return os.open(self._path(path), flags)

    def read(self, path, size, offset, fh):
        return os.pread(fh, size, offset)

    def write(self, path, data, offset, fh):
        with self.disk:
            time.sleep(self.latency + len(data) / self.bandwidth)
            n = os.pwrite(fh, data, offset)
            self.written += n
            return n

    def truncate(self, path, length, fh=None):
        os.truncate(self._path(path), length)

    def flush(self, path, fh):
        return 0

    def fsync(self, path, datasync, fh):
        os.fsync(fh)
        return 0

    def release(self, path, fh):
        os.close(fh)
        return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('backing', help='the directory the files really go to')
    ap.add_argument('mountpoint')
    ap.add_argument('--bandwidth', type=float, required=True, help='bytes per second written')
    ap.add_argument('--latency', type=float, default=0.0, help='seconds per write(2) on top')
    args = ap.parse_args()
    if not args.bandwidth > 0:
        raise SystemExit('--bandwidth must be > 0')

    def announce():
        # The mount is up once the mount point's device differs from its parent's.
        parent = os.stat(os.path.dirname(os.path.abspath(args.mountpoint))).st_dev
        while os.stat(args.mountpoint).st_dev == parent:
            time.sleep(0.02)
        print('mounted', flush=True)

    threading.Thread(target=announce, daemon=True).start()
    # Big writes: the kernel hands the filesystem up to 128 KiB per write, not page by page.
    FUSE(SlowWrites(os.path.abspath(args.backing), args.bandwidth, args.latency),
         args.mountpoint, foreground=True, nothreads=False, big_writes=True,
         max_write=131072)


if __name__ == '__main__':
    main()
